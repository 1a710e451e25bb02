"""``python -m keyframe_lfd.cli``: the ``keyframe-lfd`` command."""

import sys

from keyframe_lfd.cli import main

sys.exit(main())
