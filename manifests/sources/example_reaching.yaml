# Source config of the scripted two-link reaching logs that the tests and benchmarks record
# (fierce_data/sim/reaching.py). Every key is documented in fierce_data/source_config.py.
source: example_reaching
robot: planar-2link
clock:
  camera: front            # one step per camera frame
horizon: 8                 # chunk horizon H (points of one JointTrajectory)
episode:
  t_max_s: 4.0             # declared task time; a sidecar value wins
cameras:
  - name: front
    topic: /camera/front/compressed
    stamp: header          # capture time, not the time the recorder received it
    max_age_ms: 60
state:
  topic: /joint_states
  fields: [position]
  names_field: name
  stamp: header
  max_age_ms: 60
command:
  topic: /arm/joint_trajectory
  message: trajectory      # each message is a chunk planned at its header stamp
  points_field: points
  fields: [positions]
  time_from_start_field: time_from_start
  names_field: joint_names
  space: joint_position
  frame: base_link
  units: {angle: rad}
  stamp: header
  max_age_ms: 100
gripper:
  command:
    topic: /gripper/command
    fields: [data]
    stamp: receive
    convention: {open: 0.08, closed: 0.0}   # finger opening width in metres
    max_age_ms: 150
  state:
    topic: /gripper/width
    fields: [data]
    stamp: receive
    convention: {open: 0.08, closed: 0.0}
    max_age_ms: 60
task:
  text: reach the red target
outcome:
  sidecar: "{stem}.outcome.yaml"
intervention_topic: /intervention
