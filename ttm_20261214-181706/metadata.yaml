rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 599989681605
  files:
  - duration:
      nanoseconds: 599989681605
    message_count: 601
    path: ttm_20261214-181706.mcap
    starting_time:
      nanoseconds_since_epoch: 1797272227769079955
  message_count: 601
  relative_file_paths:
  - ttm_20261214-181706.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1797272227769079955
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 601
    topic_metadata:
      name: /diagnostics
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: diagnostic_msgs/msg/DiagnosticArray
      type_description_hash: 
        RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
  version: 9
