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
