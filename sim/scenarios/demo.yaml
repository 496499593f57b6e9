# A short day for the demo and quick checks: three workpieces, one heat each, both cranes busy
# (a more even split than the paper's so both are seen at work), 30 minutes at 1 FPS.
name: demo
description: Three workpieces heated once, forged and dispatched in 30 minutes by both cranes.
start_time: "2024-10-01T06:00:00.000Z"
duration_s: 1800
fps: 1
cranes:
  travel_height_mm: 1800
  home_x_mm: {crane-1: 62000, crane-2: 1000}
  work_split: {crane-1: 0.6, crane-2: 0.4}
  reassign_after_s: 120
handling:
  grasp_align_s: {min: 1, max: 9}
  release_align_s: {min: 0, max: 2}
pauses:
  loaded_stop_probability: 0.4
  idle_wait_probability: 0.4
arrivals:
  per_period: 3
  period_s: 1800
  window_s: 90
  first_number: 1
routes:
  - name: one-heat
    arrival_dwell_s: {min: 20, max: 90}
    stops:
      - {kind: furnace, dwell_s: {min: 60, max: 150}}
      - {kind: forging, dwell_s: {min: 30, max: 60}}
      - {kind: exit}
camera_layout:
  cameras:
    - {id: c1, role: longitudinal, position_mm: [500, 11400, 16000], target_mm: [30000, 11400, 0],
       horizontal_fov_deg: 70}
    - {id: c2, role: longitudinal, position_mm: [66500, 11400, 16000], target_mm: [37000, 11400, 0],
       horizontal_fov_deg: 70}
    - {id: c3, role: transverse, position_mm: [33500, 300, 14000], target_mm: [33500, 16000, 0],
       horizontal_fov_deg: 90}
realism:
  sensor_noise_sigma: 2.0
  jpeg_quality: 85
  smoke_density: 0.1
  smoke_plumes: 1
  vibration_px: 0.3
