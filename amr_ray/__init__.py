"""amr-ray: evolving Augmented Replay Memory for DDPG agents on Ray Tune."""

__version__ = "0.1.0"
