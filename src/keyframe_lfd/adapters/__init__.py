"""Environments over simulators no one here wrote, each behind an optional extra.

- :mod:`keyframe_lfd.adapters.metaworld`: any Meta-World v3 task with a scripted policy
  (``pip install 'keyframe_lfd[metaworld]'``), as the skill ``"metaworld:<task>"``.
"""
