"""``python -m hemsmc``: the same as the ``hemsmc`` command."""
import sys

from hemsmc.host.cli import main

sys.exit(main())
