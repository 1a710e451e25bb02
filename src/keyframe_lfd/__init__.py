"""keyframe_lfd: keyframe learning from demonstration with goal-model-guided self-improvement."""

__version__ = "0.1.0"
