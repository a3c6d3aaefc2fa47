"""Several datasets as one training set (``exotraj train --dataset A,B --root ROOT_A,ROOT_B``).

Each dataset is read and prepared on its own (:func:`~exotraj.data.preprocess.load_prepared`:
its reader, the same pre-processing recipe, each trial calibrated at its own standing start), so
a trial's windows are exactly those a single-dataset load gives. The prepared trials are then
concatenated. Subject names that occur in more than one dataset are prefixed with their dataset
(``trq-estimation:pilot02``); the others keep their names.

Subject selectors (``--train-subjects`` / ``--test-subjects``): ``DATASET:SUBJECT``,
``DATASET:*`` (every subject of that dataset) or a plain name when exactly one dataset has it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from exotraj.errors import ConfigError

SEP = ":"
ALL = "*"


@dataclass
class MultiData:
    """The concatenated prepared trials, the recipe, and per dataset its root and final subject names."""

    prepared: list
    config: object
    datasets: list[dict] = field(default_factory=list)
    #: (dataset, original subject) -> the subject name in ``prepared``
    names: dict[tuple[str, str], str] = field(default_factory=dict)

    def resolve(self, selectors: list[str] | None) -> list[str]:
        """The final subject names of ``selectors`` (see the module docstring), in order, no duplicates."""
        out: list[str] = []
        for sel in selectors or []:
            for name in _match(sel, self.names, [d["dataset"] for d in self.datasets]):
                if name not in out:
                    out.append(name)
        return out

    def record(self) -> list[dict]:
        return [dict(d) for d in self.datasets]


def parse_datasets(dataset: str, root: str | None) -> list[tuple[str, str | None]]:
    """``(name, root)`` pairs of equal-length comma lists (an empty root entry, or no ``root`` at
    all: the reader's default folder)."""
    names = [x.strip() for x in dataset.split(",")]
    if not all(names):
        raise ConfigError(f"--dataset: empty name in {dataset!r}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"--dataset: {dup} listed twice in {dataset!r}")
    if root is None:
        roots: list[str | None] = [None] * len(names)
    else:
        roots = [x.strip() or None for x in root.split(",")]
        if len(roots) != len(names):
            raise ConfigError(f"--root: {len(roots)} folder(s) ({root!r}) for {len(names)} dataset(s) ({dataset!r}); "
                              f"give one per dataset, in the same order (an empty entry: the default folder)")
    return list(zip(names, roots))


def _split_selector(sel: str, datasets: list[str]) -> tuple[str | None, str]:
    if SEP in sel:
        ds, subj = sel.split(SEP, 1)
        if ds in datasets:
            return ds, subj
    return None, sel


def _match(sel: str, names: dict[tuple[str, str], str], datasets: list[str]) -> list[str]:
    ds, subj = _split_selector(sel, datasets)
    if ds is not None:
        hit = [v for (d, s), v in names.items() if d == ds and (subj == ALL or s == subj)]
        if not hit:
            have = sorted(s for d, s in names if d == ds)
            raise ConfigError(f"subject {sel!r}: dataset {ds} has no subject {subj!r} (it has: {', '.join(have)})")
        return hit
    hit = [(d, v) for (d, s), v in names.items() if s == subj or v == subj]
    if len({d for d, _ in hit}) > 1:
        raise ConfigError(f"subject {sel!r} is in several datasets ({', '.join(sorted({d for d, _ in hit}))}); "
                          f"name it as DATASET{SEP}{subj}")
    if not hit:
        raise ConfigError(f"subject {sel!r} is in none of the datasets {datasets}; subjects: "
                          f"{', '.join(sorted(names.values()))}")
    return [v for _, v in hit]


def load_multi(specs: list[tuple[str, str | None]], features="kang-1imu", selectors: list[str] | None = None,
               preprocess: dict | None = None) -> MultiData:
    """Read and prepare every dataset of ``specs`` (:func:`parse_datasets`) and concatenate them.

    ``selectors``: the subjects wanted (None: all of every dataset). A dataset named in a
    ``DATASET:SUBJECT`` selector only is read for those subjects; one with a ``DATASET:*`` or a
    plain-name selector is read whole (which of its subjects a plain name means is only known
    then) and then narrowed to the selected subjects."""
    from exotraj.data.preprocess import load_prepared

    datasets = [n for n, _ in specs]
    named: dict[str, set[str]] = {n: set() for n in datasets}
    whole = set(datasets) if not selectors else set()
    plain: set[str] = set()
    for sel in selectors or []:
        ds, subj = _split_selector(sel, datasets)
        if ds is None:
            plain.add(subj)
            whole |= set(datasets)
        elif subj == ALL:
            whole.add(ds)
        else:
            named[ds].add(subj)
    loaded, cfg = [], None
    for name, root in specs:
        if name not in whole and not named[name]:
            continue
        P, cfg_d = load_prepared(name, root, features, None if name in whole else sorted(named[name]), preprocess)
        cfg = cfg or cfg_d
        loaded.append((name, root, P))
    if cfg is None:
        raise ConfigError(f"no subject selected from the datasets {datasets}")
    seen: dict[str, set[str]] = {}
    for name, _, P in loaded:
        for p in P:
            seen.setdefault(p.trial.subject, set()).add(name)
    names: dict[tuple[str, str], str] = {}
    for name, _, P in loaded:
        for s in sorted({p.trial.subject for p in P}):
            names[(name, s)] = f"{name}{SEP}{s}" if len(seen[s]) > 1 else s
    md = MultiData(prepared=[], config=cfg, names=names)
    datasets_loaded = [n for n, _, _ in loaded]
    md.datasets = [{"dataset": n, "root": r, "subjects": []} for n, r, _ in loaded]
    keep = set(md.resolve(selectors)) if selectors else set(names.values())
    for rec, (name, _, P) in zip(md.datasets, loaded):
        for p in P:
            final = names[(name, p.trial.subject)]
            if final not in keep:
                continue
            p.trial.subject = final  # the trial key follows: "trq-estimation:pilot02/<trial>"
            md.prepared.append(p)
            if final not in rec["subjects"]:
                rec["subjects"].append(final)
    md.names = {k: v for k, v in names.items() if k[0] in datasets_loaded}
    return md
