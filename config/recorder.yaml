# Defaults of recorder_node (ros2 run train_track_monitor recorder_node --ros-args --params-file config/recorder.yaml).
# Every parameter, its unit and range: nodes/params.py, or `ros2 param describe`. test_node_params checks
# that this file and the declared defaults agree.
recorder_node:
  ros__parameters:
    bag: ""                                 # output bag folder; empty: ttm_<date>-<time> in the working folder
    topics: ["axle_box/accel", "odom", "roughness/profile", "roughness/defects", "/diagnostics", "ground_truth/profile", "ground_truth/defects"]# topics to record (relative names resolve in the node's namespace)
    qos_depth: 1000                         # keep-last depth of each subscription [messages]
    flush_period_s: 1.0                     # close the open chunk this often: what a SIGKILL can lose [s]
    discovery_period_s: 0.5                 # how often to look for the topics' types [s]
