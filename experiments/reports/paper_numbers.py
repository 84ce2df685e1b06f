"""The paper's numbers, transcribed from `../shared/PAPER.md`, as data naming their source.

Each value is a `PaperValue`: the number as the paper prints it (rates as fractions, distances
in metres, speeds in m/s, episode length in steps), its standard error where printed, the table
or passage it comes from and the scale it was measured at. Numbers the paper gives only as a
range or a bound in its text keep that text (`0.5–1`, `< 1.5`) beside a representative value.
`experiments.reports.paper_rows` places them beside our rows.
"""

from __future__ import annotations

from dataclasses import dataclass

PAPER_TRAINING = "20B steps, WOMD"
PAPER_KL_COEF = 0.075  # lambda of the paper's regularised ("reg.") runs


@dataclass(frozen=True)
class PaperValue:
    """One number of the paper: value (fraction / m / m/s / steps), s.e. as printed, source
    table or passage, the scale it was measured at, and the printed text for a range or bound."""

    value: float
    se: float | None
    source: str
    scale: str
    text: str | None = None


def _values(source: str, scale: str, columns: tuple[str, ...], row: tuple, percent: set[str],
            ) -> dict[str, PaperValue]:
    """A table row of (value, se) pairs (or bare values) by column key; `percent` columns are
    printed in % by the paper and held as fractions."""
    out = {}
    for key, cell in zip(columns, row, strict=True):
        if cell is None:
            continue
        value, se = cell if isinstance(cell, tuple) else (cell, None)
        scale_by = 0.01 if key in percent else 1.0
        out[key] = PaperValue(value * scale_by, None if se is None else se * scale_by, source,
                              scale)
    return out


# ---------------------------------------------------------------- Table 1 (and the hero figure)

TABLE1_SCALE = f"{PAPER_TRAINING}, 10k held-out scenes × 10 rollouts"
TABLE1_COLUMNS = ("sp_collision", "sp_offroad", "sp_progress", "hr_score", "hr_collision",
                  "hr_at_fault", "hr_offroad", "hr_progress")
_TABLE1_PERCENT = set(TABLE1_COLUMNS) - {"hr_score"}
# Key: anchor minutes (None: unregularised, lambda 0) of the paper's PufferDrive rows.
_TABLE1_ROWS = {
    None: ((1.0, 0.4), (0.2, 0.2), (99.9, 0.1), (0.967, 0.006), (2.7, 0.5), (2.1, 0.5),
           (0.6, 0.2), (100.0, 0.0)),
    10.0: ((1.0, 0.7), (0.3, 0.2), (99.0, 0.4), (0.941, 0.007), (3.9, 0.6), (1.4, 0.4),
           (1.4, 0.4), (99.6, 0.2)),
    30.0: ((0.2, 0.1), (0.5, 0.2), (99.3, 0.3), (0.968, 0.006), (2.0, 0.4), (0.7, 0.3),
           (1.4, 0.4), (99.8, 0.1)),
    180.0: ((0.2, 0.1), (0.6, 0.4), (99.6, 0.2), (0.973, 0.005), (1.6, 0.4), (0.6, 0.2),
            (1.2, 0.3), (100.0, 0.0)),
    1800.0: ((0.0, 0.0), (0.3, 0.2), (99.7, 0.2), (0.976, 0.005), (1.4, 0.4), (0.8, 0.3),
             (1.1, 0.3), (99.9, 0.0)),
}
TABLE1 = {minutes: _values("Table 1", TABLE1_SCALE, TABLE1_COLUMNS, row, _TABLE1_PERCENT)
          for minutes, row in _TABLE1_ROWS.items()}
# Safe task completion (completion rate minus at-fault collision rate) in human-replay.
HERO = {None: PaperValue(0.979, None, "hero figure", TABLE1_SCALE),
        30.0: PaperValue(0.994, None, "hero figure", TABLE1_SCALE)}
HERO_SMART = 0.830  # SMART-tiny CLSFT, the paper's strongest imitation baseline
# SMART rows of Table 1 (no row of ours matches them): (demos, HR score).
TABLE1_SMART_HR_SCORE = (("10 min", 0.246), ("30 min", 0.379), ("3 h", 0.518),
                         ("30 h", 0.601), ("52 days", 0.654))

# ---------------------------------------------------------------- Table 2, episode length

TABLE2_SCALE = f"{PAPER_TRAINING}, interactive subset of 10k validation scenes"
TABLE2_COLUMNS = ("at_fault", "longitudinal", "lateral", "ade")
# The paper's reg. row is the 30-minute anchor at lambda 0.075 (its reference anchor).
TABLE2 = {minutes: _values("Table 2", TABLE2_SCALE, TABLE2_COLUMNS, row, {"at_fault"})
          for minutes, row in {
              None: ((2.1, 0.5), (13.327, 0.129), (2.390, 0.148), (14.074, 0.182)),
              30.0: ((0.7, 0.3), (5.559, 0.077), (1.274, 0.029), (5.927, 0.076))}.items()}
EPISODE_LENGTH = {None: PaperValue(38.0, 2.6, "Table 2 text", TABLE2_SCALE),
                  30.0: PaperValue(64.0, 3.5, "Table 2 text", TABLE2_SCALE)}

# ---------------------------------------------------------------- collision severity

SEVERITY_SCALE = f"{PAPER_TRAINING}, interactive held-out scenes, human-replay"
SEVERITY_COLUMNS = ("events", "mean_mps", "max_mps", "share_above_1mph", "share_above_5mph",
                    "share_above_15mph")
_SEVERITY_PERCENT = {"share_above_1mph", "share_above_5mph", "share_above_15mph"}
SEVERITY = {minutes: _values("severity table", SEVERITY_SCALE, SEVERITY_COLUMNS, row,
                             _SEVERITY_PERCENT)
            for minutes, row in {None: (91, 2.09, 13.71, 89.0, 54.9, 14.3),
                                 30.0: (53, 1.71, 8.09, 90.6, 54.7, 7.5)}.items()}
SEVERITY_AT_FAULT_RATE = {None: 0.050, 30.0: 0.028}  # the events' at-fault rate

# ---------------------------------------------------------------- interactive evaluation

INTERACTIVE_SCALE = f"{PAPER_TRAINING}, 200 interactive validation scenes × 10"
INTERACTIVE_COLUMNS = ("hr_score", "idm_score", "idm_at_fault", "hr_at_fault", "idm_collision",
                       "hr_collision")
_INTERACTIVE_PERCENT = set(INTERACTIVE_COLUMNS) - {"hr_score", "idm_score"}
# Key: (training scenarios, anchor minutes or None for unregularised).
_INTERACTIVE_ROWS = {
    (10, None): ((0.312, 0.010), (0.296, 0.010), (42.8, 1.1), (46.2, 1.1), (46.6, 1.1),
                 (50.1, 1.1)),
    (100, None): ((0.598, 0.011), (0.577, 0.011), (28.9, 1.0), (29.9, 1.0), (34.6, 1.1),
                  (34.3, 1.0)),
    (1000, None): ((0.868, 0.007), (0.842, 0.008), (5.8, 0.5), (7.6, 0.6), (10.1, 0.7),
                   (12.2, 0.7)),
    (10000, None): ((0.891, 0.007), (0.876, 0.007), (3.2, 0.4), (4.1, 0.4), (9.0, 0.6),
                    (10.2, 0.7)),
    (50000, None): ((0.908, 0.006), (0.893, 0.007), (3.8, 0.4), (4.9, 0.5), (7.6, 0.6),
                    (8.7, 0.6)),
    (10, 30.0): ((0.425, 0.011), (0.432, 0.011), (33.1, 1.0), (34.6, 1.1), (36.6, 1.1),
                 (37.6, 1.1)),
    (10, 180.0): ((0.361, 0.011), (0.371, 0.011), (37.3, 1.1), (39.6, 1.1), (39.8, 1.1),
                  (43.2, 1.1)),
    (100, 30.0): ((0.722, 0.010), (0.661, 0.010), (16.8, 0.8), (18.0, 0.8), (22.4, 0.9),
                  (23.6, 0.9)),
    (100, 180.0): ((0.658, 0.010), (0.629, 0.011), (21.8, 0.9), (24.0, 0.9), (25.5, 1.0),
                   (28.2, 1.0)),
    (1000, 30.0): ((0.897, 0.007), (0.858, 0.008), (4.4, 0.5), (5.9, 0.5), (8.4, 0.6),
                   (9.2, 0.6)),
    (1000, 180.0): ((0.886, 0.007), (0.866, 0.008), (5.3, 0.5), (7.0, 0.6), (9.3, 0.6),
                    (10.2, 0.7)),
    (10000, 10.0): ((0.916, 0.006), (0.858, 0.008), (3.1, 0.4), (3.0, 0.4), (8.3, 0.6),
                    (6.8, 0.6)),
    (10000, 30.0): ((0.926, 0.006), (0.892, 0.007), (3.5, 0.4), (2.4, 0.3), (7.9, 0.6),
                    (7.1, 0.6)),
    (10000, 180.0): ((0.906, 0.006), (0.873, 0.007), (3.0, 0.4), (3.5, 0.4), (7.7, 0.6),
                     (7.9, 0.6)),
    (10000, 1800.0): ((0.925, 0.006), (0.904, 0.007), (2.6, 0.4), (3.5, 0.4), (5.9, 0.5),
                      (6.0, 0.5)),
    (50000, 10.0): ((0.923, 0.006), (0.883, 0.007), (3.1, 0.4), (3.0, 0.4), (7.4, 0.6),
                    (6.9, 0.6)),
    (50000, 30.0): ((0.931, 0.006), (0.890, 0.007), (2.8, 0.4), (2.6, 0.4), (5.6, 0.5),
                    (6.0, 0.5)),
    (50000, 180.0): ((0.935, 0.005), (0.890, 0.007), (3.6, 0.4), (2.8, 0.4), (6.5, 0.5),
                     (5.2, 0.5)),
    (50000, 1800.0): ((0.949, 0.005), (0.908, 0.006), (2.2, 0.3), (2.1, 0.3), (5.2, 0.5),
                      (4.2, 0.4)),
}
# SMART on the same subset: (demos, HR score) of its rows (no row of ours matches them).
INTERACTIVE_SMART_HR_SCORE = (("10 min", 0.048), ("30 min", 0.148), ("3 h", 0.319),
                              ("30 h", 0.376), ("52 days BC", 0.383), ("52 days CLSFT", 0.433))
INTERACTIVE = {key: _values("interactive table", INTERACTIVE_SCALE, INTERACTIVE_COLUMNS, row,
                            _INTERACTIVE_PERCENT)
               for key, row in _INTERACTIVE_ROWS.items()}

# ---------------------------------------------------------------- map scaling (section text)

MAP_SCALE = f"{PAPER_TRAINING}, map scaling (anchors fixed)"
MAP_SOURCE = "section \"The role of scenario metadata\""


def _text(value: float, text: str) -> PaperValue:
    return PaperValue(value, None, MAP_SOURCE, MAP_SCALE, text)


# Key: (training scenarios, anchor minutes or None). The text's unregularised "at-fault" names
# no mode; it is read as human-replay, as the regularised sentence beside it says.
MAP_SCALING = {
    (10, None): {"hr_at_fault": _text(0.14, "14"), "hr_collision": _text(0.252, "25.2")},
    (50000, None): {"hr_at_fault": _text(0.0075, "0.5–1"), "hr_collision": _text(0.02, "2"),
                    "gap": _text(0.015, "1.5")},
    (10, 30.0): {"hr_at_fault": _text(0.14, "14")},
    (50000, 30.0): {"hr_at_fault": _text(0.007, "0.7"), "gap": _text(0.002, "~0.2")},
}

# ---------------------------------------------------------------- BC anchors

ANCHOR_SCALE = "WOMD anchors, held-out validation (open loop) and validation scenes (closed loop)"
ANCHOR_COLUMNS = ("top1", "within5", "sp_route", "sp_score", "hr_route", "closed_loop_score")
# Key: anchor minutes (the paper's 0.2 h is its 10-minute budget, printed rounded).
ANCHORS = {minutes: _values("BC anchors table", ANCHOR_SCALE, ANCHOR_COLUMNS, row,
                            {"top1", "within5"})
           for minutes, row in {
               10.0: (23.4, 72.4, (0.720, 0.012), (0.215, 0.013), (0.765, 0.007),
                      (0.242, 0.009)),
               30.0: (36.1, 87.3, (0.719, 0.011), (0.277, 0.014), (0.800, 0.006),
                      (0.371, 0.011)),
               180.0: (48.2, 92.6, (0.835, 0.010), (0.502, 0.017), (0.842, 0.006),
                       (0.538, 0.011)),
               1800.0: (52.8, 94.9, (0.932, 0.007), (0.685, 0.016), (0.873, 0.006),
                        (0.666, 0.010))}.items()}
ANCHOR_LOSS = {10.0: 15.677, 30.0: 5.269, 180.0: 1.641, 1800.0: 1.266}

# ---------------------------------------------------------------- inferred expert actions

EXPERT_SCALE = "10,240 pooled WOMD SDC samples (delta-local model)"
EXPERT_COLUMNS = ("route_progress", "collision", "offroad", "ade", "lateral_deviation",
                  "longitudinal_deviation")
EXPERT = {kind: _values("inferred-expert table", EXPERT_SCALE, EXPERT_COLUMNS, row,
                        {"route_progress", "collision", "offroad"})
          for kind, row in {
              "discrete": (100.0, (0.4, 0.1), (1.2, 0.2), (0.097, 0.002), (0.096, 0.002),
                           (0.004, 0.000)),
              "continuous": (100.0, 0.0, (0.8, 0.1), (0.001, 0.000), (0.001, 0.000),
                             (0.001, 0.000))}.items()}

# ---------------------------------------------------------------- realism

REALISM_SCALE = f"{PAPER_TRAINING}, WOSAC meta-score (rollout protocol not given)"
REALISM = {None: {"metametric": PaperValue(0.680, None, "realism text", REALISM_SCALE)},
           30.0: {"metametric": PaperValue(0.725, None, "realism text", REALISM_SCALE)}}
REALISM_SMART = 0.755  # SMART-tiny CLSFT
REALISM_UNREG_KINEMATIC = 0.22  # the text's "largest deficits in the kinematic (0.22)" group

# ---------------------------------------------------------------- single- vs multi-agent

SINGLE_SCALE = f"{PAPER_TRAINING}, single- vs multi-agent training"
SINGLE_SOURCE = "single- vs multi-agent text"
SINGLE_VS_MULTI = {
    "human-replay": {"hr_at_fault": PaperValue(0.0025, None, SINGLE_SOURCE, SINGLE_SCALE,
                                               "0.2–0.3"),
                     "sp_at_fault": PaperValue(0.010, None, SINGLE_SOURCE, SINGLE_SCALE,
                                               "0.8–1.2")},
    "self-play": {"sp_collision": PaperValue(0.015, None, SINGLE_SOURCE, SINGLE_SCALE, "< 1.5"),
                  "hr_collision": PaperValue(0.015, None, SINGLE_SOURCE, SINGLE_SCALE,
                                             "< 1.5")},
}
