rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 2354940926
  files:
  - duration:
      nanoseconds: 2354940926
    message_count: 427
    path: rollout-008.mcap
    starting_time:
      nanoseconds_since_epoch: 1750000000000100000
  message_count: 427
  relative_file_paths:
  - rollout-008.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1750000000000100000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 25
    topic_metadata:
      name: /camera/corner/image/compressed
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/CompressedImage
      type_description_hash: 
        RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a
  - message_count: 95
    topic_metadata:
      name: /robot/ee_pose
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  - message_count: 95
    topic_metadata:
      name: /robot/gripper_state
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 24
    topic_metadata:
      name: /policy/action_chunk
      offered_qos_profiles: []
      serialization_format: cdr
      type: fierce_msgs/msg/ActionChunk
      type_description_hash: 
        RIHS01_636c0a2801e00b56891057b58795b389d7387441c87b1e39a0e550c85ad7ab48
  - message_count: 188
    topic_metadata:
      name: /robot/command
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Float32MultiArray
      type_description_hash: 
        RIHS01_0599f6f85b4bfca379873a0b4375a0aca022156bd2d7021275d116ed1fa8bfe0
  - message_count: 0
    topic_metadata:
      name: /operator/intervention
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Bool
      type_description_hash: 
        RIHS01_feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9
  version: 9
