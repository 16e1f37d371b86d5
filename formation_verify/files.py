"""Writing output files so that a reader never sees half of one (a leaf module).

Every single-file output (certificate JSON, HTML report, config template) goes through
:func:`write_text_atomic`; whole output folders are swapped in by
``commands.simulate.atomic_output_dir``; compiled libraries by ``numeric.build``.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["write_text_atomic"]


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file in the same folder, then rename.

    The file gets the mode a plain ``open`` would give (0666 less the umask), not mkstemp's 0600.
    An interrupted write leaves the target as it was and removes the temporary file.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent))
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
