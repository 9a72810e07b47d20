"""The ROS 2 shell: the only place that imports rclpy (estimator, simulator, recorder)."""
from ..pipeline.blas import limit_blas_threads

limit_blas_threads()           # before numpy is imported (pipeline/blas.py)
