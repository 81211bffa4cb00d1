"""emse3: robust stereo visual odometry with EM-SE(3) (Dubbelman, van der Mark, Groen, IROS 2008)."""
__version__ = "0.1.0"
