"""Today's speed targets, in one place (each with the issue that set it); every benchmark prints
the ones it measures with :func:`target_line`, so a table is read against what is asked now."""
from __future__ import annotations

TARGETS = {
    "readers": "read a 60-marker x 100 000-frame C3D <= 2 s, and solve its 14 clusters to 6-DoF "
               "<= 2 s (issue 4)",
    "solver": "whole solve() >= 20 000 take frames/s on one onnxruntime thread (issue 15)",
    "cli": "solve() >= 20 000 take frames/s on one thread (issue 15); peak memory of the CLI solve of "
           "a 60-minute 120 Hz 14-plate take <= 400 MB, whatever the length (issue 15)",
    "blender_pipeline": "a 10-minute 120 Hz 14-RBM take, import -> calibrate -> solve -> keys, "
                        "<= 20 s end to end (issue 7; kept with refinement on, issue 11)",
    "evaluate": "an evaluation under the realistic capture protocol costs at most 2x the clean one "
                "(issue 10)",
    "site_map": "the automatic site map of a 10-minute take <= 1 s beyond reading it (issue 13)",
    "site_map_solve": "none set (a check that the automatic map loses no accuracy; clean numbers, "
                      "one validation clip, issue 13)",
    "refine": "refine >= 3 000 take frames/s on one thread (goal 10 000), so a 10-minute take adds <= 12 s "
              "(issue 11)",
    "keys": "keying a 10-minute take: bulk linear keys without FCurve.update() (issue 15: update() and "
            "per-key interpolation were ~70 % of keying time)",
    "stream": "peak memory of the CLI solve of a 60-minute 120 Hz 14-plate take <= 400 MB and "
              "independent of take length beyond that (issue 15)",
    "retarget": "none set (retarget, smoothing and foot-lock speed are reported, issue 14)",
    "batch": "none set (takes/minute for 1 and 2 workers and the per-take overhead are reported, issue 16)",
    "train_feed": "data loading that never starves the trainer: the step time split measured (issue 12; "
                  "no number set)",
    "body": "none set (forward() speed is reported, issue 2)",
    "synthesis": "none set (synthesis speed is reported, issue 3)",
}


def target_line(name: str) -> str:
    return f"target: {TARGETS[name]}"
