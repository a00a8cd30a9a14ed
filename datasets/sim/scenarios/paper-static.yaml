name: paper-static
description: Section 5.3 - camera at (1.0, 0.5, 1.15) yaw 45 deg, 1920x1080, only the nine POI windows rendered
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
  resolution: [1920, 1080]
  rate_hz: 50
  intrinsics: [1560.0, 1560.0, 959.07, 524.86]
  exposure_s: 0.002
  iso: 500
  line_time_s: 7.0e-6
  frame_jitter_s: 2.2e-4
  windows_px: [[200, 200], [500, 200], [800, 200], [200, 500], [500, 500], [800, 500], [200, 800], [500, 800], [800, 800]]
  window_half_px: 32         # 64x64 windows: the 32x32 POI plus a 16 px margin
imu: {preset: mid}
body: {shadow: false}
trajectory:
  kind: static
  poses:
    - {position_m: [1.0, 0.5, 1.15], yaw_deg: 45, pitch_deg: 0, roll_deg: 0, duration_s: 4.0}
