# Defaults of estimator_node (ros2 run train_track_monitor estimator_node --ros-args --params-file config/estimator.yaml).
# Every parameter, its unit and range: nodes/params.py, or `ros2 param describe`. test_node_params checks
# that this file and the declared defaults agree.
estimator_node:
  ros__parameters:
    input: "block"                          # axle-box input form: axle_box/accel blocks or the eight Imu topics
    vehicle: ""                             # vehicle YAML file; empty: the reference ICE3-type car
    modes: 16                               # modes of the reduced model; 0: the full 35-DOF model
    track: ""                               # track YAML under each wheel (e.g. config/track_ballasted.yaml); empty: a rigid track (on a track use 32 modes)
    fs_Hz: 1000.0                           # sample rate of the axle-box accelerometers [Hz]
    imu_timeout_s: 0.05                     # Imu form: an instant is released this long after newer stamps, complete or not [s]
    odom_timeout_s: 0.5                     # odometry older than this (stream time) is absent: ERROR, no profile [s]
    accel_qos_depth: 100                    # keep-last depth of the axle_box/accel subscription [messages]
    odom_qos_depth: 100                     # keep-last depth of the odom subscription [messages]
    imu_qos_depth: 1000                     # keep-last depth of each Imu subscription [messages]
    imu_best_effort: false                  # Imu subscriptions best effort instead of reliable
    diagnostics_period_s: 1.0               # period of /diagnostics [s]
    method: "dkf"                           # estimator: the DKF, or the rivals (augmented KF, double integration)
    Qv: 10000000000.0                       # DKF random-walk input noise Q^v (L-curve: train-track-monitor tune) [N^2]
    Qw: 1.0e-10                             # DKF state noise Q^w [model units^2]
    Qr: 0.01                                # DKF measurement noise Q^r [(m/s^2)^2]
    discretisation: "lagrange"              # the model's input hold: lagrange (degree 5, exact on a smooth rail) or the chapter's foh (9 % low at 1 kHz on a smooth rail)
    accel_lowpass_order: 0                  # order of the accelerometers' Butterworth anti-alias low-pass; 0: none
    accel_lowpass_Hz: 0.0                   # cut-off of the accelerometers' low-pass (below fs_Hz/2) [Hz]
    variant: "consistent"                   # DKF form: 'consistent' (prediction, then the updates) or the chapter's 'paper' ordering
    dx_m: 0.04                              # chainage step of the published profile [m]
    highpass_wavelength_m: 1000.0           # cut-off wavelength of the drift high-pass; 0: off [m]
    wheelset_mass_scale: 1.0                # calibrated wheelset mass, a factor on the vehicle file's (tune --calibrate)
    track_stiffness_scale: 1.0              # calibrated track stiffness, a factor on the track file's (tune --calibrate --track)
    track_damping_scale: 1.0                # calibrated track damping, a factor on the track file's (tune --calibrate --track)
    saturation_mps2: 490.0                  # samples at or beyond this magnitude are treated as missing [m/s^2]
    max_fill_s: 0.01                        # holes and NaN runs up to this long are interpolated; longer ones restart the filter [s]
    silent_s: 0.2                           # a channel without a changing finite value this long is reported silent [s]
    detect: true                            # detect isolated defects on the fused profile
    defect_threshold: 6.0                   # defect detection score (robust sigmas of the matched filter)
    defect_min_mm: 0.1                      # defects shallower than this are not reported [mm]
    defect_limits: ""                       # severity limits YAML (alert/intervention/immediate depths per defect kind, quality limits per speed class); empty: the shipped config/limits.yaml
    defect_separation_m: 1.0                # one defect is reported per this distance [m]
    quality_segment_m: 200.0                # segment length of the track quality index; 0: off [m]
    dint_highpass_Hz: 0.5                   # double integration only: its drift high-pass [Hz]
    chainage_measure_cells: 1               # chainage from the data: a wheelbase delay measurement every this many speed cells (chainage.cell_s = 0.1 s); larger: cheaper, fewer measurements [cells]
    channel_gains: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]   # relative sensitivity of each channel, w1_left..w4_right (tune --calibrate); divided out before the filter
    calibration_file: estimator_params.yaml # ~/save_calibration writes the settings in use here
    max_stamp_jump_s: 2.0                   # samples stamped further ahead are held until resync_samples rows confirm them [s]
    resync_samples: 200                     # consecutive consistent rows that confirm a stamp jump, or a stream behind the last stamp [samples]
    max_speed_mps: 150.0                    # odometry faster than this is rejected [m/s]
    chainage_tolerance_m: 5.0               # odometry further than this off its predecessor's s + v dt is an outlier [m]
    relocalise_after: 5                     # consecutive consistent odometry messages that confirm a chainage jump [messages]
    max_odom_gap_s: 60.0                    # odometry further apart is checked like a jump [s]
    min_speed_mps: 2.0                      # slower is not mapped; motion resuming restarts the filter [m/s]
    max_gap_mapped_m: 5.0                   # mapped samples further apart in chainage are not bridged [m]
    max_unmapped_s: 30.0                    # samples waiting longer for odometry are dropped [s]
