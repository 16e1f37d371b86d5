"""``python -m formation_verify`` is the same as the ``formation-verify`` command."""
from formation_verify.cli import main

# guarded: the worker processes of a local cluster (``--workers N``) are started by spawning,
# which imports this module again under another name
if __name__ == "__main__":
    raise SystemExit(main())
