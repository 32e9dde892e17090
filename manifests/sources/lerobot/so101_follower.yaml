# A LeRobot dataset recorded with `lerobot-record` on an SO-100 / SO-101 follower arm (the most
# common robot on the Hub), in any of the layouts fierce reads (v2.0, v2.1, v3.0). Copy this
# file, set `source` and `clock.fps` to the dataset's (meta/info.json `fps`), and list the
# cameras the dataset has (`observation.images.<name>` features; cameras left out are not
# needed, even when their videos are missing).
format: lerobot
source: so101_follower
robot: SO-101 follower (5 Feetech STS3215 joints and a gripper)
description: Teleoperated with an SO-101 leader arm; the action is the leader's joint reading.
clock: {fps: 30}                 # the dataset's fps: stamps come from its timestamp column
horizon: 1                       # one command per frame, no chunks in the data
cameras:
  - {name: front, topic: observation.images.front}
  - {name: wrist, topic: observation.images.wrist, required: false}
state:
  topic: observation.state       # names: the dataset's feature names (shoulder_pan.pos, ...)
command:
  topic: action
  space: joint_position
  frame: joints
  units: {angle: deg}
  dim_kinds: [angle, angle, angle, angle, angle, gripper]
  gripper_convention: {open: 100.0, closed: 0.0}
gripper:
  state:
    topic: observation.state
    fields: ["[5]"]
    convention: {open: 100.0, closed: 0.0}
task: {topic: task}
outcome: {sidecar: null}         # lerobot-record verifies no outcome: outcomes stay unknown
provenance:
  clock: "meta/info.json fps of the dataset (lerobot-record --dataset.fps, 30 by default)"
  state: "lerobot robots/so_follower/so_follower.py: observation '<motor>.pos' for shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper, in that order"
  command: "lerobot so_follower.py send_action: the action is the goal position of each motor (the leader's reading), absolute joint positions"
  command.units: "so_follower config use_degrees=True (lerobot's default): body joints in degrees. Datasets recorded with use_degrees=False hold [-100, 100] of each joint's calibrated range, not an angle: declare dim_kinds other for those"
  gripper: "so_follower.py: gripper MotorNormMode.RANGE_0_100, 0..100 of the calibrated travel; which end is open depends on the calibration: uncertain, checked by the audit's gripper-command against measured-gripper correlation"
