"""The calibration as a TOML file that ``--config`` accepts (``calibrated.toml``).

Every calibrated value is written in its section with its unit and its provenance
("calibrated from FILE (...)") as a comment (:func:`calibration_toml`).
"""

from __future__ import annotations

from twin.ident.refinement import Calibration


def calibration_toml(calibration: Calibration) -> str:
    """The calibrated values as TOML for ``--config``, each with its unit and provenance as a comment.

    Parameters
    ----------
    calibration : Calibration
        The calibration.
    """
    import json

    from twin.core.config import describe

    units = {r["name"]: r["unit"] for r in describe(calibration.config)}
    values = calibration.values
    sections: dict[str, list[str]] = {}
    for name, v in values.items():
        sec, _, leaf = name.rpartition(".")
        val = (
            ("true" if v else "false")
            if isinstance(v, bool)
            else repr(float(v))
            if isinstance(v, float)
            else str(v)
            if isinstance(v, int)
            else json.dumps(str(v))
        )
        sections.setdefault(sec, []).append(f"{leaf} = {val}  # {units.get(name, '')}; {calibration.provenance[name]}")
    lines = [
        "# afm-twin stage calibrated from " + ", ".join(r.source for r in calibration.records),
        "# use with: python scenarios/<scenario>.py --config THIS_FILE",
        "",
    ]
    for sec in sorted(sections):
        lines.append(f"[{sec}]")
        lines.extend(sections[sec])
        lines.append("")
    return "\n".join(lines)
