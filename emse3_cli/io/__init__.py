"""Input/output at the edges: calibrations and stereo sequences on disk (cv2 and yaml live here)."""
from .calibration import CalibrationFile, Rectifier, load_calibration, read_calibration, stereo_rectify
from .sequences import LAYOUTS, Sequence, open_sequence, read_kitti_poses, read_tum

__all__ = ["Sequence", "open_sequence", "load_calibration", "read_calibration", "Rectifier",
           "CalibrationFile", "stereo_rectify", "read_kitti_poses", "read_tum", "LAYOUTS"]
