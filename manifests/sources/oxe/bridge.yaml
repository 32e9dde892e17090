# Bridge V2 (WidowX 250, 5 Hz) as RLDS: the convention of its logged data, not of any loader's
# relabeled copy. The test fixture in tests/fixtures/rlds/bridge_dataset is Octo's debug copy.
format: rlds
source: bridge
dataset: bridge_dataset
robot: WidowX 250 6-DoF
description: Kitchen-style tabletop manipulation, teleoperated with a VR controller.
clock: {fps: 5}
horizon: 1                       # one command per step, no chunks in the data
cameras:
  - {name: image_0, topic: observation/image_0}
  - {name: image_1, topic: observation/image_1, required: false}
  - {name: image_2, topic: observation/image_2, required: false}
  - {name: image_3, topic: observation/image_3, required: false}
state:
  topic: observation/state
  fields: ["[0:6]"]
  names: [x, y, z, roll, pitch, yaw]
command:
  topic: action
  names: [dx, dy, dz, droll, dpitch, dyaw, gripper]
  space: eef_pose_delta
  frame: base_link
  units: {position: m, angle: rad}
  rotation: euler_xyz
  dim_kinds: [position, position, position, angle, angle, angle, gripper]
  gripper_convention: {open: 1.0, closed: 0.0, binary: false, relative: false}
gripper:
  state:
    topic: observation/state
    fields: ["[6]"]
    convention: {open: 1.0, closed: 0.0}
task: {topic: language_instruction}
outcome: {sidecar: null}
provenance:
  clock: "Open X-Embodiment dataset overview (Bridge: 5 Hz control)"
  state: "octo/data/oxe/oxe_dataset_configs.py bridge_dataset: proprio POS_EULER; octo/data/oxe/oxe_standardization_transforms.py bridge_dataset_transform: EEF_state = state[:6], gripper_state = state[-1:]"
  command: "octo bridge_dataset_transform: action[:6] is the end-effector delta (octo then relabels it with state differences, relabel_actions), action[-1] the gripper, which octo binarizes"
  gripper: "octo bridge_dataset_transform keeps action[-1] as +1 = open, 0 = close (binarize_gripper_actions only thresholds): continuous, absolute"
