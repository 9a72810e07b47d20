# Defaults of simulator_node (ros2 run train_track_monitor simulator_node --ros-args --params-file config/simulator.yaml).
# Every parameter, its unit and range: nodes/params.py, or `ros2 param describe`. test_node_params checks
# that this file and the declared defaults agree.
simulator_node:
  ros__parameters:
    mode: "synthesise"                      # synthesise a full-model run, or replay a bag
    scenario: "S2"                          # synthesise: the evaluation scenario preset
    duration_s: 60.0                        # synthesise: length of the run [s]
    seed: 1                                 # synthesise: random seed of rails and noise
    speed_kmh: 0.0                          # synthesise: constant speed; 0: the scenario's [km/h]
    vehicle: ""                             # synthesise: vehicle YAML; empty: the reference car
    fs_Hz: 1000.0                           # synthesise: sample rate (the estimator's fs_Hz must match) [Hz]
    input: "block"                          # synthesise: publish blocks or the eight Imu topics
    block_len: 20                           # synthesise: samples per axle_box/accel block (20: 50 Hz at 1 kHz) [samples]
    bag: ""                                 # replay: the bag folder
    rate: 1.0                               # playback speed: 1 is real time [x]
    start_delay_s: 0.5                      # wait before the first message (discovery) [s]
    wait_for_subscribers: 0                 # also wait until this many subscribers match the input topic(s)
    shutdown_when_done: false               # exit after the last message
