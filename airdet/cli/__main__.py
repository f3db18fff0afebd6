"""``python -m airdet.cli`` (and ``torchrun -m airdet.cli``) run the ``airdet`` command."""
import sys

from . import main

sys.exit(main())
