# The paper's hot forging shop (Kong, Cho & Cho, section 4.1, Fig. 5): a 67 x 22.8 x 18.6 m yard,
# five furnaces (11.1 m door face, 5.8 m deep, 7.25 m high) along the far long wall, one forging
# station, an exit bay for dispatch, two overhead cranes on one set of rails, cameras c1 and c2
# looking along the yard and c3 across it, all at 1 FPS. theta = delta = 800 mm, the shortest
# workpiece. The camera calibration below is nominal (computed from the intended mounting
# positions); a calibrated site from `forgetrace calibrate` or the twin replaces it.
name: Paper forging shop
floorplan:
  width_mm: 67000
  depth_mm: 22800
  height_mm: 18600
regions:
  - name: yard
    kind: yard
    polygon: [[0, 0], [67000, 0], [67000, 22800], [0, 22800]]
  - name: furnace-1
    kind: furnace
    polygon: [[500, 17000], [11600, 17000], [11600, 22800], [500, 22800]]
  - name: furnace-2
    kind: furnace
    polygon: [[11900, 17000], [23000, 17000], [23000, 22800], [11900, 22800]]
  - name: furnace-3
    kind: furnace
    polygon: [[23300, 17000], [34400, 17000], [34400, 22800], [23300, 22800]]
  - name: furnace-4
    kind: furnace
    polygon: [[34700, 17000], [45800, 17000], [45800, 22800], [34700, 22800]]
  - name: furnace-5
    kind: furnace
    polygon: [[46100, 17000], [57200, 17000], [57200, 22800], [46100, 22800]]
  - name: forging
    kind: forging
    polygon: [[58500, 12000], [66500, 12000], [66500, 22300], [58500, 22300]]
  - name: exit
    kind: exit
    polygon: [[58500, 0], [67000, 0], [67000, 4500], [58500, 4500]]
cameras:
  - id: c1
    role: longitudinal
    frame_width_px: 640
    frame_height_px: 480
    fps: 1
    homography:
      - [0.0, 934.4444444444, -1138266.6666666667]
      - [2206.3040991, -1494.6666666667, -694617.31172]
      - [0.0, -0.1311111111, 1.0]
    vertical_displacement: [0.0, 0.01321392]
  - id: c2
    role: longitudinal
    frame_width_px: 640
    frame_height_px: 480
    fps: 1
    homography:
      - [0.0, -9718.8888888889, 1205266.6666666667]
      - [-2206.3040991, -1494.6666666667, 717417.31172]
      - [0.0, -0.1311111111, 1.0]
    vertical_displacement: [0.0, 0.01321392]
  - id: c3
    role: transverse
    frame_width_px: 640
    frame_height_px: 480
    fps: 1
    homography:
      - [103.14096367, 158.63369024, 494.89162539]
      - [0.0, -71.042075102, 51233.780727]
      - [0.0, 0.0047353340371, 1.0]
    vertical_displacement: [0.0, 0.01753225]
cranes:
  - id: crane-1
    name: Crane 1
    rail: bay-1
  - id: crane-2
    name: Crane 2
    rail: bay-1
furnace_doors:
  - id: door-1
    furnace: furnace-1
    left: [2500, 17000]
    right: [9600, 17000]
    height_mm: 4000
  - id: door-2
    furnace: furnace-2
    left: [13900, 17000]
    right: [21000, 17000]
    height_mm: 4000
  - id: door-3
    furnace: furnace-3
    left: [25300, 17000]
    right: [32400, 17000]
    height_mm: 4000
  - id: door-4
    furnace: furnace-4
    left: [36700, 17000]
    right: [43800, 17000]
    height_mm: 4000
  - id: door-5
    furnace: furnace-5
    left: [48100, 17000]
    right: [55200, 17000]
    height_mm: 4000
thresholds:
  theta_mm: 800
  delta_mm: 800
localization: homography
