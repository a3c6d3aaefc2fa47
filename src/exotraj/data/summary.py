"""Dataset summary: subjects, trials, minutes, activity and condition shares, channel ranges."""

from __future__ import annotations

import numpy as np

from exotraj.data.channels import ACTIVITIES
from exotraj.data.trial import Trial


def summarize(trials: list[Trial]) -> dict:
    rates = sorted({t.sample_rate_hz for t in trials})
    n = sum(len(t) for t in trials)
    counts = np.zeros(len(ACTIVITIES))
    for t in trials:
        counts += np.bincount(t.activity, minlength=len(ACTIVITIES))
    channels: dict[str, dict] = {}
    for name in sorted(set.intersection(*(set(t.channels) for t in trials))):
        vals = np.concatenate([t.channels[name] for t in trials])
        channels[name] = {"unit": trials[0].units[name], "min": float(vals.min()), "max": float(vals.max()),
                          "mean": float(vals.mean()), "std": float(vals.std())}
    per_subject = {}
    per_condition: dict[str, dict] = {}
    for t in trials:
        s = per_subject.setdefault(t.subject, {"trials": 0, "minutes": 0.0})
        s["trials"] += 1
        s["minutes"] += t.duration_s / 60
        c = per_condition.setdefault(t.condition, {"trials": 0, "minutes": 0.0, "share": 0.0, "per_subject": {}})
        c["trials"] += 1
        c["minutes"] += t.duration_s / 60
        c["share"] += len(t) / n
        c["per_subject"][t.subject] = c["per_subject"].get(t.subject, 0.0) + t.duration_s / 60
    return {
        "subjects": sorted(per_subject),
        "trials": len(trials),
        "minutes": sum(t.duration_s for t in trials) / 60,
        "samples": n,
        "sample_rate_hz": rates[0] if len(rates) == 1 else rates,
        "activities": {a: float(c / n) for a, c in zip(ACTIVITIES, counts) if c > 0},
        "per_subject": per_subject,
        "conditions": dict(sorted(per_condition.items())),
        "channels": channels,
    }


def summary_markdown(s: dict) -> str:
    lines = [
        f"subjects: {', '.join(s['subjects'])}  |  trials: {s['trials']}  |  minutes: {s['minutes']:.1f}  |  "
        f"rate: {s['sample_rate_hz']} Hz",
        "",
        "| subject | trials | minutes |", "|---|---:|---:|",
        *[f"| {k} | {v['trials']} | {v['minutes']:.1f} |" for k, v in s["per_subject"].items()],
        "",
        "| activity | share |", "|---|---:|",
        *[f"| {k} | {v:.1%} |" for k, v in s["activities"].items()],
        "",
        *_condition_lines(s),
        "| channel | unit | min | max | mean | std |", "|---|---|---:|---:|---:|---:|",
        *[f"| {k} | {v['unit']} | {v['min']:.3g} | {v['max']:.3g} | {v['mean']:.3g} | {v['std']:.3g} |"
          for k, v in s["channels"].items()],
    ]
    return "\n".join(lines)


def _condition_lines(s: dict) -> list[str]:
    """Share of samples and minutes per condition (e.g. treadmill speed), when trials name one."""
    conds = s.get("conditions", {})
    if not conds or set(conds) == {""}:
        return []
    subjects = s["subjects"]
    return ["| condition | trials | minutes | share | " + " | ".join(f"{x} min" for x in subjects) + " |",
            "|---|---:|---:|---:|" + "---:|" * len(subjects),
            *[f"| {k or '(none)'} | {v['trials']} | {v['minutes']:.1f} | {v['share']:.1%} | "
              + " | ".join(f"{v['per_subject'].get(x, 0.0):.1f}" for x in subjects) + " |" for k, v in conds.items()],
            ""]
