"""wildmotion: markerless 3D kinematics and force estimation of animals from multi-camera video."""

__version__ = "0.1.0"
