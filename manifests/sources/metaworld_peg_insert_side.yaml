# MetaWorld peg-insert-side-v3 rollouts recorded by `fierce sim generate`
# (fierce_data/sim/peg_insert_corpus.py, the simulator in peg_insert.py); the bundled sample in data/sample/ is such a corpus.
# Declarations come from MetaWorld's SawyerXYZEnv: a command is [dx, dy, dz, grip] in [-1, 1];
# set_xyz_action moves the mocap target by action * action_scale with action_scale = 1/100 m,
# so one action unit is 1 cm; the fingers get [grip, -grip]: +1 closes, -1 opens. The
# observation's gripper_distance_apart is 1 when open and 0 when closed.
source: metaworld_peg_insert_side
robot: sawyer (MetaWorld, MuJoCo)
clock:
  camera: corner             # 10 Hz, every 8th control step
horizon: 8                   # chunk horizon H: 8 control steps of 12.5 ms
episode:
  t_max_s: 6.25              # MetaWorld max_path_length 500 x 12.5 ms (sidecars repeat it)
cameras:
  - name: corner
    topic: /camera/corner/image/compressed
    stamp: header            # render time; the recorder receives frames 2-6 ms later
    max_age_ms: 60
state:
  topic: /robot/ee_pose      # 40 Hz with driver clock jitter
  fields: [pose.position]
  names: [ee_x, ee_y, ee_z]
  stamp: header
  max_age_ms: 40
command:
  topic: /policy/action_chunk   # one message per replan: the whole H x 4 chunk
  message: trajectory
  points_field: data            # flat float32[] of H x 4 values
  names: [dx, dy, dz, grip]
  dim_kinds: [position, position, position, gripper]
  gripper_convention: {open: -1.0, closed: 1.0}
  space: eef_pose_delta
  frame: world
  units: {position: cm}         # 1 action unit = action_scale 1/100 m
  period_ms: 12.5               # commands run open-loop, one per control step
  stamp: header                 # stamped with the observation time it was planned from
  max_age_ms: 150
gripper:
  state:
    topic: /robot/gripper_state
    fields: [position]
    stamp: header
    convention: {open: 1.0, closed: 0.0}
    max_age_ms: 40
task:
  text: insert the peg into the hole from the side
outcome:
  sidecar: "{stem}.outcome.yaml"
intervention_topic: /operator/intervention
