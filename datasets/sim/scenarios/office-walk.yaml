name: office-walk
description: a larger 8 m x 6 m office with 8 LEDs, a table and a pillar; a smooth loop with the body shadow on
room:
  id: office-room           # 8 m x 6 m office, 8 LEDs; aliased bins at 50 fps: 1 3 6 9 13 17 20 22
  seed: 7373
  ceiling_height_m: 2.8
  floor_bounds_m: [[0.0, 0.0], [8.0, 6.0]]
  led_power_w: 4.0 
  led_intensity_noise_rel: 0.05
  wall_albedo: 0.5
  leds:
    - {position_m: [1.0, 1.5, 2.8], frequency_hz: 101}
    - {position_m: [3.0, 1.5, 2.8], frequency_hz: 103}
    - {position_m: [5.0, 1.5, 2.8], frequency_hz: 106}
    - {position_m: [7.0, 1.5, 2.8], frequency_hz: 109}
    - {position_m: [1.0, 4.5, 2.8], frequency_hz: 113}
    - {position_m: [3.0, 4.5, 2.8], frequency_hz: 117}
    - {position_m: [5.0, 4.5, 2.8], frequency_hz: 120}
    - {position_m: [7.0, 4.5, 2.8], frequency_hz: 122}
  floor:
    default: gray_mat
    zones:
      - {material: matte_wood, polygon_m: [[5.5, 0.0], [8.0, 0.0], [8.0, 6.0], [5.5, 6.0]]}
  obstacles:
    - {kind: box, min_m: [3.6, 2.6, 0.0], max_m: [4.4, 3.4, 0.75]}     # a table
    - {kind: cylinder, center_xy_m: [2.0, 3.0], radius_m: 0.15, height_m: 2.8}  # a pillar
camera:
  resolution: [640, 360]
  rate_hz: 50
  hfov_deg: 64
  lever_arm_m: [-0.02, 0.05, -0.004]
  exposure_s: 0.002
  iso: 500
  line_time_s: 2.0e-5
  frame_jitter_s: 2.2e-4
imu: {preset: mid}
body: {shadow: true}
trajectory:
  kind: walk
  turns: smooth
  speed_m_s: 1.1
  phone_height_m: 1.15
  pitch_deg: 28
  waypoints_m: [[0.80, 0.80], [4.00, 1.00], [7.20, 0.80], [7.30, 3.00], [7.20, 5.20], [5.00, 4.60], [3.00, 5.20], [0.80, 5.20], [1.00, 3.00], [1.20, 1.40]]
