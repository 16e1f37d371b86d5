"""``python -m formation_verify`` is the same as the ``formation-verify`` command."""
from formation_verify.cli import main

raise SystemExit(main())
