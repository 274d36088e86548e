"""``thesis-repro``: one console script in front of the per-chapter and shared command lines.

    thesis-repro train CHAPTER [ARGS]   one run or a named experiment of a chapter (CHAPTER: ddpg, naf, qprop, tdm);
                                        ARGS are those of ``python papers/<chapter>/train.py`` (``--help`` lists them)
    thesis-repro sweep ARGS             python -m common.sweep   (an experiment grid, cell by cell, resumable)
    thesis-repro report ARGS            python -m common.report  (tables and plots of a grid's runs)
    thesis-repro claims ARGS            python -m common.claims  (the CLAIMS.md verdicts from the committed tables)
    thesis-repro evaluate ARGS          python -m common.api     (test episodes of a trained run's policy)
    thesis-repro show ARGS              python -m common.video   (a video of a trained run's policy)

Each subcommand runs the very ``main`` of the command it names, so flags, output folders, progress lines
and exit codes are the same either way. The chapters' entry points are found through the
``thesis_repro.train`` entry-point group of pyproject.toml (``common`` never imports ``papers``).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points

SHARED = {"sweep": "common.sweep:main", "report": "common.report:main", "claims": "common.claims:main",
          "evaluate": "common.api:main", "show": "common.video:main"}


def _load(target: str) -> Callable[[list[str]], int]:
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


def trainers() -> dict[str, str]:
    """CHAPTER -> ``module:main`` of its train command (the ``thesis_repro.train`` entry points)."""
    return {ep.name: ep.value for ep in entry_points(group="thesis_repro.train")}


def _usage() -> str:
    return (__doc__.split("\n\n")[1] + "\n").replace("CHAPTER: ddpg, naf, qprop, tdm",
                                                       "CHAPTER: " + ", ".join(sorted(trainers())))


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd == "train":
        known = trainers()
        if not rest or rest[0] not in known:
            got = repr(rest[0]) if rest else "nothing"
            print(f"error: thesis-repro train needs a chapter, one of {sorted(known)}; got {got}", file=sys.stderr)
            return 2
        return int(_load(known[rest[0]])(rest[1:]) or 0)
    if cmd not in SHARED:
        print(f"error: unknown command {cmd!r}; known: train, {', '.join(SHARED)}", file=sys.stderr)
        return 2
    return int(_load(SHARED[cmd])(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
