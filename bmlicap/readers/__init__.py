"""Readers of the real datasets' formats into :class:`~bmlicap.readers.base.Sequence` records.

One module per format; ``bmlicap.data.read`` picks one from the path.
"""
from bmlicap.readers.base import DatasetFormatError, Sequence
from bmlicap.readers.lidarhuman26m import read_lidarcap_hdf5, read_lidarhuman26m_raw
from bmlicap.readers.livehps import read_livehps_pickle
from bmlicap.readers.sloper4d import read_sloper4d

__all__ = ["Sequence", "DatasetFormatError", "read_lidarcap_hdf5", "read_lidarhuman26m_raw",
           "read_sloper4d", "read_livehps_pickle"]
