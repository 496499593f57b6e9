# Training data for the activity classifier: the paper's shop, cameras, cranes, handling times
# and realism (paper.yaml), but a busy half hour: eight workpieces arriving within ten minutes,
# short furnace and press dwells and both cranes at work, so a run holds many grasps and
# releases seen from both layouts' angles instead of a shift's few. No camera faults: a clip's
# frames are what is learned from.
name: handling
description: >-
  A busy half hour of the paper's shop for activity-classifier training: eight workpieces,
  each heated, forged, cooled in the yard and dispatched, both cranes working.
start_time: "2024-10-01T06:00:00.000Z"
duration_s: 1800
fps: 1
cranes:
  kinematics:
    bridge: {max_speed_mm_s: 1200, max_accel_mm_s2: 300}
    trolley: {max_speed_mm_s: 500, max_accel_mm_s2: 250}
    hoist: {max_speed_mm_s: 150, max_accel_mm_s2: 200}
  rail_x_mm: {min: 1000, max: 66000}
  min_separation_mm: 6000
  travel_height_mm: 1800
  home_x_mm: {crane-1: 62000, crane-2: 1000}
  work_split: {crane-1: 0.6, crane-2: 0.4}
  reassign_after_s: 120
handling:
  tong_open_s: {min: 4, max: 7}
  tong_close_s: {min: 6, max: 10}
  grasp_align_s: {min: 1, max: 9}
  release_align_s: {min: 0, max: 2}
  tong_clearance_mm: 500
  empty_tong_opening_mm: 600
pauses:
  loaded_stop_probability: 0.45
  loaded_stop_s: {min: 20, max: 60}
  idle_wait_probability: 0.45
  idle_wait_s: {min: 15, max: 55}
doors:
  travel_s: 15
  approach_mm: 1200
arrivals:
  per_period: 8
  period_s: 1800
  window_s: 600
  first_number: 1
sizes:
  length_mm: {min: 800, max: 2600}
  diameter_mm: {min: 300, max: 700}
routes:
  - name: quick-heat
    arrival_dwell_s: {min: 20, max: 120}
    stops:
      - {kind: furnace, dwell_s: {min: 60, max: 180}}
      - {kind: forging, dwell_s: {min: 30, max: 90}}
      - {kind: yard, dwell_s: {min: 30, max: 120}}
      - {kind: exit}
places:
  yard_y_mm: [4000, 8500, 13000]
  yard_spacing_x_mm: 6000
  furnace_slots: 2
  furnace_depth_mm: 2500
  forging_surface_mm: 900
thermal:
  ambient_c: 30
  furnace_c: {min: 1180, max: 1280}
  heating_tau_s: 400
  cooling_tau_s_per_mm: 2.5
camera_layout:
  # Hung at 12 m, below the 14 m rails, so a crane parked near an end wall passes over a camera
  # instead of filling its view. Rectilinear lenses: the renderer can distort, but the product's
  # calibration (a homography and P) has no distortion model yet.
  cameras:
    - {id: c1, role: longitudinal, position_mm: [500, 11400, 12000], target_mm: [30000, 11400, 0],
       horizontal_fov_deg: 70, width: 640, height: 480, fps: 1}
    - {id: c2, role: longitudinal, position_mm: [66500, 11400, 12000], target_mm: [37000, 11400, 0],
       horizontal_fov_deg: 70, width: 640, height: 480, fps: 1}
    - {id: c3, role: transverse, position_mm: [33500, 300, 12000], target_mm: [33500, 16000, 0],
       horizontal_fov_deg: 90, width: 640, height: 480, fps: 1}
realism:
  sensor_noise_sigma: 3.0
  jpeg_quality: 70
  flicker_amplitude: 0.03
  lighting_drift_amplitude: 0.10
  lighting_drift_period_s: 7200
  glare_strength: 0.6
  smoke_density: 0.25
  smoke_plumes: 3
  vibration_px: 0.6
  occluders:
    - {min_mm: [22800, 16400, 0], max_mm: [23400, 17000, 18600]}
    - {min_mm: [45600, 16400, 0], max_mm: [46200, 17000, 18600]}
