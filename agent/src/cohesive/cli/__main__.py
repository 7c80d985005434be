"""``python -m cohesive.cli`` runs the ``cohesive`` command."""

import sys

from cohesive.cli import main

sys.exit(main())
