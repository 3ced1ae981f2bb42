"""bmlicap.configs on dacite: round trips (and through a weights_only checkpoint), the number
rules, unknown keys and wrong types named by their path, overrides."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from bmlicap.configs import diff, from_dict, override, to_dict


@dataclasses.dataclass(frozen=True)
class Level:
    points: int = 64
    radius: float = 0.2


@dataclasses.dataclass(frozen=True)
class Inner:
    levels: tuple[Level, ...] = (Level(), Level(32, 0.4))
    scale: tuple[float, float] | None = (0.9, 1.1)
    mode: str = "centroid"


@dataclasses.dataclass(frozen=True)
class Outer:
    inner: Inner = Inner()
    extra: Inner | None = None
    lr: float = 1e-4
    steps: int = 10
    flag: bool = False


def test_round_trip_keeps_tuples_and_nested_dataclasses(tmp_path):
    cfg = Outer(extra=Inner(scale=None, levels=(Level(8, 0.1),)), lr=3e-4)
    data = to_dict(cfg)
    assert data["inner"]["levels"] == [{"points": 64, "radius": 0.2}, {"points": 32, "radius": 0.4}]
    back = from_dict(Outer, data)
    assert back == cfg and hash(back) == hash(cfg) and isinstance(back.inner.levels, tuple)
    torch.save({"config": data}, tmp_path / "ck.pt")
    assert from_dict(Outer, torch.load(tmp_path / "ck.pt", weights_only=True)["config"]) == cfg
    assert diff(data, to_dict(Outer())) == "extra"


def test_numbers_read_as_before():
    cfg = from_dict(Outer, {"lr": "3e-4", "steps": 20.0, "inner": {"levels": [{"radius": 1}]}})
    assert cfg.lr == 3e-4 and cfg.steps == 20 and type(cfg.steps) is int and cfg.inner.levels[0].radius == 1.0
    with pytest.raises(ValueError, match=r"config\.lr: got 'fast', expected float"):
        from_dict(Outer, {"lr": "fast"})
    with pytest.raises(ValueError, match=r"config\.steps: got 2\.5"):
        from_dict(Outer, {"steps": 2.5})


def test_unknown_keys_are_named_by_their_path():
    with pytest.raises(ValueError, match=r"unknown key config\.inner\.levels\.0\.size \(expected one of \[.points., .radius.\]\)"):
        from_dict(Outer, {"inner": {"levels": [{"size": 3}]}})
    with pytest.raises(ValueError, match=r"unknown key config\.extra\.bogus \(expected one of \['levels', 'mode', 'scale'\]\)"):
        from_dict(Outer, {"extra": {"bogus": 1}})
    with pytest.raises(ValueError, match="expected a mapping"):
        from_dict(Outer, [1, 2])


def test_overrides():
    cfg = override(Outer(), ["lr=0.5", "extra={mode: none}", "inner.scale=null", "inner.levels=[{points: 4}]"])
    assert cfg.lr == 0.5 and cfg.extra == Inner(mode="none") and cfg.inner.scale is None
    assert cfg.inner.levels == (Level(4, 0.2),)
    for bad, match in (("lr", "expected KEY=VALUE"), ("nope=1", "no key 'nope'"), ("lr=[", "not valid YAML")):
        with pytest.raises(ValueError, match=match):
            override(Outer(), [bad])
