rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    mfdi.model_version: ema-1
    mfdi.noise_std: '0.02'
    mfdi.realisation: '800000103'
    mfdi.sample: short_circuit_b
    mfdi.seed: '103'
    mfdi.true_k: '[0.0, 0.0, 0.0, 0.6, 0.0, 0.0, 0.0]'
  duration:
    nanoseconds: 575000000
  files:
  - duration:
      nanoseconds: 575000000
    message_count: 24
    path: short_circuit_b.mcap
    starting_time:
      nanoseconds_since_epoch: 1735689600000000000
  message_count: 24
  relative_file_paths:
  - short_circuit_b.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1735689600000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 24
    topic_metadata:
      name: /ema/stator_currents
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 256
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
      type: mfdi_msgs/msg/StatorCurrents
      type_description_hash: 
        RIHS01_d22ff9d31223c167534381150a603cb566c76ad21716cdc2e7181247e4fc8f97
  version: 9
