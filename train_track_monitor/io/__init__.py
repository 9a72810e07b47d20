"""Input/output without numerics: shipped-file paths, YAML, ROS message codecs, rosbag2 MCAP bags.

Imports nothing else of the package.
"""
