# The paper's hot forging shop (Kong, Cho & Cho, section 4.1, Fig. 5): a 67 x 22.8 x 18.6 m yard,
# five furnaces (11.1 m door face, 5.8 m deep, 7.25 m high) along the far long wall, one forging
# station, an exit bay for dispatch, two overhead cranes on one set of rails, cameras c1 and c2
# looking along the yard and c3 across it, all at 1 FPS. theta = delta = 800 mm, the shortest
# workpiece. The camera calibration below is nominal: the product's own calibration from an exact
# survey of the twin's `paper` camera layout (sim/scenarios/paper.yaml, landmarks without pixel
# noise); a calibrated site from `forgetrace calibrate` or the twin replaces it.
name: Paper forging shop
floorplan:
  width_mm: 67000
  depth_mm: 22800
  height_mm: 18600
regions:
  - name: yard
    kind: yard
    polygon: [[0, 0], [67000, 0], [67000, 22800], [0, 22800]]
  # A crane reaching into a furnace sets the piece on the hearth 2.5 m past the door line
  # (the twin's furnace places, sim/scenarios/paper.yaml's furnace_depth_mm).
  - name: furnace-1
    kind: furnace
    polygon: [[500, 17000], [11600, 17000], [11600, 22800], [500, 22800]]
    reach_depth_mm: 2500
  - name: furnace-2
    kind: furnace
    polygon: [[11900, 17000], [23000, 17000], [23000, 22800], [11900, 22800]]
    reach_depth_mm: 2500
  - name: furnace-3
    kind: furnace
    polygon: [[23300, 17000], [34400, 17000], [34400, 22800], [23300, 22800]]
    reach_depth_mm: 2500
  - name: furnace-4
    kind: furnace
    polygon: [[34700, 17000], [45800, 17000], [45800, 22800], [34700, 22800]]
    reach_depth_mm: 2500
  - name: furnace-5
    kind: furnace
    polygon: [[46100, 17000], [57200, 17000], [57200, 22800], [46100, 22800]]
    reach_depth_mm: 2500
  - name: forging
    kind: forging
    polygon: [[58500, 12000], [66500, 12000], [66500, 22300], [58500, 22300]]
    # the press's anvil, surveyed: where every piece at the press is set down and picked up
    handling_point: [60000, 17150]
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
      - [-3.054341601e-05, 80.9885506, -122527.2994]
      - [239.4664774, -210.72577, -65229.28727]
      - [-3.126740693e-09, -0.01848472388, 1.0]
    vertical_displacement: [7.06801428e-05, 0.01168532535]
    projection:
      - [296.4145305, -457.0074094, -120.5751421, 6508582.931]
      - [50.11141481, -7.951917628e-06, -513.7554838, 6140009.701]
      - [0.9262954528, -4.540253766e-07, -0.3767980019, 4058.440025]
  - id: c2
    role: longitudinal
    frame_width_px: 640
    frame_height_px: 480
    fps: 1
    homography:
      - [0.0005741598015, -1319.467256, 189527.2701]
      - [-239.4668856, -210.7263004, 88029.43025]
      - [7.229194532e-09, -0.01848476558, 1.0]
    vertical_displacement: [-5.934610773e-05, 0.01181438883]
    projection:
      - [-296.4144721, 457.0063199, -120.5756764, 15948583.08]
      - [-50.11158982, 5.833144137e-05, -513.7547944, 9497463.848]
      - [-0.9262951726, -7.969065373e-08, -0.3767986906, 66120.16949]
  - id: c3
    role: transverse
    frame_width_px: 640
    frame_height_px: 480
    fps: 1
    homography:
      - [3291.932221, 7301.406889, -1019918.499]
      - [-7.017096319e-05, -1933.684404, 1317019.988]
      - [-5.6623757e-08, 0.2179524715, 1.0]
    vertical_displacement: [-0.0005477083333, 0.01434275]
    projection:
      - [320.0025056, 254.2412801, -194.3214414, -8464441.884]
      - [0.0001332911237, -3.645263348, -399.9836121, 4800941.732]
      - [3.594342088e-07, 0.7945042448, -0.6072585981, 7048.867668]
cranes:
  - id: crane-1
    name: Crane 1
    rail: bay-1
    travel_height_mm: 1800
    max_height_mm: 4500
    tong_length_mm: 1800
  - id: crane-2
    name: Crane 2
    rail: bay-1
    travel_height_mm: 1800
    max_height_mm: 4500
    tong_length_mm: 1800
# Cranes on one rail set cannot pass each other, so their order along x names them: crane-2
# works the low-x end (furnace 1), crane-1 the forging end.
rail_order:
  bay-1: [crane-2, crane-1]
# Their bridges and bumpers keep the two cranes at least 6 m apart along x (the twin's
# min_separation_mm).
rail_separation_mm: 6000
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
  # The tongs come down to 1.2 m at the press (a workpiece on its 0.9 m anvil) and lower in the
  # yard and the furnaces; at the 1.8 m travel height they are not handling.
  handling_height_mm: 1500
  # Eq. 4 is tested on the median of each crane's last 5 fixes (1: the raw fixes, as the
  # paper): one far camera alone places a crane with metres of jitter.
  stillness_median_fixes: 5
  # A crane hidden 18-80 s before a furnace, the press or the exit reached in with its trolley
  # and handled there (grasp if empty, release if loaded): the far camera that alone sees the
  # press and the far furnaces shows the crane too small for its clips to tell.
  reach_in_min_s: 18
  reach_in_max_s: 80
  # One far camera alone frames the press: its fixes there fall metres short, before furnace 5,
  # which c2 frames too. A reach-in stand that a camera framing its place never saw is slid up
  # to 5 m along the rails, to the nearest other region's front whose framing cameras all saw it
  # (workers/pipeline.py stand_place).
  reach_in_slide_mm: 5000
  # A handling no two views measured the gripper of happens late in the crane's hidden stretch
  # (or its stand): on the twin's validation days (paper, seeds 1001 and 1003) the median grasp
  # fell at 65 % of the hidden stretch and the median release at 58 %; the grasps in sight of
  # one camera role only at 65 % of their stands (models/activity.md).
  grasp_at: 0.65
  release_at: 0.58
  # A grasp or a release takes the tongs down and up again: among the pipeline stands of the
  # activity dataset's training days (DATA/pipeline-*.jsonl: start, end, label; models/activity.md)
  # 1 of 226 with a handling was shorter than 8 s, and 203 of 671 without one.
  min_handling_s: 8
# Floor localization: left unset, triangulation with each camera's P when every camera has one
# (on the twin its median error is a third of the paper's eq. 2-3, bench/localization.py), else
# the paper's model. `localization: projective` or `localization: homography` fixes the choice.
# Reports cut days and shifts on the shop's wall clock: an IANA zone and the shift starts
# (`early=06:00,late=14:00,night=22:00` names them). A request's `tz` and `shifts` override.
time_zone: UTC
shifts: "06:00,14:00,22:00"
