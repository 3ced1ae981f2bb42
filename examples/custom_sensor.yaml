# A custom spinning LiDAR for simlidar (load with simlidar.sensors.load_sensor).
# Fields are those of simlidar.sensors.Sensor; angles are radians unless the key ends in _deg.
name: my-32-beam
mode: 1024x10
scan: spinning
frame_rate: 10.0          # Hz
min_range: 0.5            # m
max_range: 80.0           # m
range_sigma: 0.02         # m, 1 sigma at short range
range_sigma_per_m: 0.0001 # m of sigma per m of range
divergence_deg: 0.2       # full beam cone
columns: 1024             # azimuth columns per revolution
# 32 beams evenly from +15 deg (ring 0) down to -25 deg; a list of degrees works too.
elevations_deg: {top: 15.0, bottom: -25.0, count: 32}
azimuth_start_deg: 180.0  # column 0 points backward
clockwise: true           # azimuth decreases with time, seen from above
# Datasheet detection: an 80 % and a 10 % target are seen at these ranges with probability
# datasheet_detection (leave both out: 10 % at max_range, the radar equation for 80 %).
range_at_80: 80.0         # m
range_at_10: 30.0         # m
datasheet_detection: 0.9
# Range precision (1 sigma, m) at signal-to-noise ratios; leave out to scale Ouster's curve
# so that range_sigma is its high-SNR value.
precision: [[12, 0.10], [100, 0.03], [250, 0.02]]
divergence_vertical_deg: 0.1  # the beam's full angle along the elevation (0: circular)
# A unit's own beams instead of elevations_deg: an Ouster metadata JSON, a ROS velodyne
# driver calibration YAML, or elevations_deg / azimuth_offsets_deg / firing_delays (s):
# calibration: my_unit_metadata.json
# or a unit simlidar ships, by name: calibration: ouster-os1-128 (or velodyne-hdl64e)
