"""Check and mend a recording file: verify it, or repair the temporary file of a killed run.

A recorder writes ``.recording.rrd.tmp`` and renames it to ``recording.rrd`` when it closes. A
hard kill (SIGKILL, ``os._exit``, power loss) leaves the temporary file, readable but without
the footer a clean close writes; :func:`repair` rewrites it into a valid ``recording.rrd``
(``python -m twin.io.rerun repair runs/.../.recording.rrd.tmp``) and :func:`verify` checks a file.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def verify(path: str | os.PathLike) -> tuple[bool, str]:
    """Run ``rerun rrd verify`` on ``path``; returns (ok, output).

    Parameters
    ----------
    path : path-like
        The ``.rrd`` file to check.
    """
    p = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)], capture_output=True, text=True)
    return p.returncode == 0, (p.stdout + p.stderr).strip()


def repair(tmp_path: str | os.PathLike, out_path: str | os.PathLike | None = None) -> Path:
    """Turn the temporary file of a hard-killed run into a valid recording.

    ``.recording.rrd.tmp`` lacks the footer a clean close writes; ``rerun rrd optimize``
    rewrites its chunks (recording and blueprint) into a valid file. The default output is
    the final name (``recording.rrd`` beside it).

    Parameters
    ----------
    tmp_path : path-like
        The temporary file, e.g. ``runs/.../.recording.rrd.tmp``.
    out_path : path-like, optional
        Output file (written atomically). Default: ``tmp_path`` without the leading ``.`` and
        the ``.tmp`` suffix; for a ``*.rrd`` input, ``*.repaired.rrd`` beside it.

    Returns
    -------
    Path
        The written recording.
    """
    tmp_path = Path(tmp_path)
    if out_path is None:
        name = tmp_path.name
        if name.startswith(".") and name.endswith(".tmp"):
            name = name[1:-4]
        elif not name.endswith(".rrd"):
            name += ".rrd"
        else:
            name = name[:-4] + ".repaired.rrd"
        out_path = tmp_path.with_name(name)
    out_path = Path(out_path)
    part = out_path.with_name(f".{out_path.name}.repair.tmp")
    p = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "optimize", str(tmp_path), "-o", str(part)],
        capture_output=True,
        text=True,
    )
    if p.returncode != 0:
        part.unlink(missing_ok=True)
        raise RuntimeError(f"rerun rrd optimize failed: {p.stderr.strip()[-500:]}")
    os.replace(part, out_path)
    return out_path


def main(argv: list[str] | None = None) -> int:
    """``python -m twin.io.rerun repair FILE [OUT]`` / ``... verify FILE``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 on success, 1 when ``verify`` finds the file invalid.
    """
    import argparse

    ap = argparse.ArgumentParser(prog="python -m twin.io.rerun", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("repair", help="make a valid recording.rrd from the .tmp file of a killed run")
    r.add_argument("file")
    r.add_argument("out", nargs="?")
    v = sub.add_parser("verify", help="rerun rrd verify")
    v.add_argument("file")
    a = ap.parse_args(argv)
    if a.cmd == "repair":
        print(repair(a.file, a.out))
        return 0
    ok, text = verify(a.file)
    print(text)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
