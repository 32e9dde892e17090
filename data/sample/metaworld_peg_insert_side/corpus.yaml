branch_rows: 124
branch_sets: 31
env: peg-insert-side-v3
failure_modes:
  arm_stuck: 0
  grasp_missed: 0
  grasp_stalled: 14
  peg_dropped: 16
  peg_out_of_reach: 2
outcomes:
  deadline: 3
  failure: 32
  intervention: 2
  success: 13
outcomes_by_policy:
  scripted-chunked-noise0.6-lapse0.01:
    deadline: 3
    failure: 7
    intervention: 2
    success: 13
  scripted-chunked-noise1.0-lapse0.02:
    failure: 25
regenerate: fierce sim generate --out data/sample/metaworld_peg_insert_side --rollouts
  50 --seed 0 --image-size 128 --branch-states 1 --candidates 4 --repeats 24 --branch-rollouts
  50
spec:
  branch_rollouts:
  - 0
  - 1
  - 2
  - 3
  - 4
  - 5
  - 6
  - 7
  - 8
  - 9
  - 10
  - 11
  - 12
  - 13
  - 14
  - 15
  - 16
  - 17
  - 18
  - 19
  - 20
  - 21
  - 22
  - 23
  - 24
  - 25
  - 26
  - 27
  - 28
  - 29
  - 30
  - 31
  - 32
  - 33
  - 34
  - 35
  - 36
  - 37
  - 38
  - 39
  - 40
  - 41
  - 42
  - 43
  - 44
  - 45
  - 46
  - 47
  - 48
  - 49
  branch_spacing: 48
  branch_states: 1
  camera_every: 8
  candidates: 4
  grip_fade:
  - 0.0
  - 0.006
  grip_strength:
  - 0.3
  - 1.0
  horizon: 8
  image_size: 128
  interventions:
  - 5
  - 17
  jpeg_quality: 90
  policies:
  - lapse: 0.02
    noise: 1.0
    policy_id: scripted-chunked-noise1.0-lapse0.02
    round: 0
    speed:
    - 0.5
    - 1.0
  - lapse: 0.01
    noise: 0.6
    policy_id: scripted-chunked-noise0.6-lapse0.01
    round: 1
    speed:
    - 0.5
    - 1.0
  repeats: 24
  rollouts: 50
  seed: 0
  state_every: 2
  unverified:
  - 8
  - 21
