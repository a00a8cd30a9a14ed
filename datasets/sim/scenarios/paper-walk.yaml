name: paper-walk
description: the six paths of the paper's Figure 19A walked right to left (high x to low x), body shadow on
room:
  id: paper-room            # the 4.0 m x 4.0 m room of the paper's Section 4.1
  seed: 4141                # fixtures and floor texture; shared by paper-calib and the walks
  ceiling_height_m: 2.6
  floor_bounds_m: [[-0.5, -0.5], [4.5, 4.5]]   # walls 0.5 m beyond the 4 m x 4 m LED coverage square
  led_power_w: 4.0 
  led_intensity_noise_rel: 0.05
  wall_albedo: 0.4
  leds:
    - {position_m: [1.0, 0.5, 2.6], frequency_hz: 101}
    - {position_m: [1.0, 3.0, 2.6], frequency_hz: 106}
    - {position_m: [3.2, 0.5, 2.6], frequency_hz: 113}
    - {position_m: [3.2, 3.0, 2.6], frequency_hz: 120}
  floor: {default: white_mat}
camera:
  resolution: [640, 360]
  rate_hz: 50
  hfov_deg: 64
  lever_arm_m: [-0.02, 0.05, -0.004]
  exposure_s: 0.002          # SS 1/500 s, ISO 500 (paper Section 5.2.1)
  iso: 500
  line_time_s: 2.0e-5
  frame_jitter_s: 2.2e-4
imu: {preset: mid}
body: {shadow: true, radius_m: 0.2, height_m: 1.8, offset_m: 0.35}
trajectory:
  kind: walk
  turns: stop               # stand, turn, walk back diagonally to the next lane's start
  speed_m_s: 1.1
  phone_height_m: 1.15
  pitch_deg: 28
  waypoints_m: [[3.60, 0.50], [0.40, 0.50], [3.60, 1.10], [0.40, 1.10], [3.60, 1.70], [0.40, 1.70], [3.60, 2.30], [0.40, 2.30], [3.60, 2.90], [0.40, 2.90], [3.60, 3.50], [0.40, 3.50]]
