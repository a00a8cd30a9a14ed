name: paper-ranging
description: Section 5.1 ranging - LED 0 alone, phone flat 1.15 m above floor points at d0 = 0..3.5 m (0.5 m steps)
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
    - {position_m: [1.0, 3.0, 2.6], frequency_hz: 106, enabled: false}
    - {position_m: [3.2, 0.5, 2.6], frequency_hz: 113, enabled: false}
    - {position_m: [3.2, 3.0, 2.6], frequency_hz: 120, enabled: false}
  floor: {default: white_mat}
camera:
  resolution: [640, 360]
  rate_hz: 50
  hfov_deg: 64
  exposure_s: 0.002
  iso: 500
  line_time_s: 2.0e-5
  frame_jitter_s: 2.2e-4
imu: {preset: mid}
body: {shadow: false}
trajectory:
  kind: static              # the camera's optical axis hits the floor point d0 from LED 0's foot
  poses:
    - {position_m: [1.0000, 0.5000, 1.15], yaw_deg: 0, pitch_deg: 0, roll_deg: 0, duration_s: 2.0}   # d0 = 0.0 m
    - {position_m: [1.3254, 0.8796, 1.15], yaw_deg: 0, pitch_deg: 0, roll_deg: 0, duration_s: 2.0}   # d0 = 0.5 m
    - {position_m: [1.6508, 1.2593, 1.15], yaw_deg: 0, pitch_deg: 0, roll_deg: 0, duration_s: 2.0}   # d0 = 1.0 m
    - {position_m: [1.9762, 1.6389, 1.15], yaw_deg: 0, pitch_deg: 0, roll_deg: 0, duration_s: 2.0}   # d0 = 1.5 m
    - {position_m: [2.3016, 2.0185, 1.15], yaw_deg: 0, pitch_deg: 0, roll_deg: 0, duration_s: 2.0}   # d0 = 2.0 m
    - {position_m: [2.6270, 2.3981, 1.15], yaw_deg: 0, pitch_deg: 0, roll_deg: 0, duration_s: 2.0}   # d0 = 2.5 m
    - {position_m: [2.9524, 2.7778, 1.15], yaw_deg: 0, pitch_deg: 0, roll_deg: 0, duration_s: 2.0}   # d0 = 3.0 m
    - {position_m: [3.2778, 3.1574, 1.15], yaw_deg: 0, pitch_deg: 0, roll_deg: 0, duration_s: 2.0}   # d0 = 3.5 m
