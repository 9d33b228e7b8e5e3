"""The report's context sections: the tuning summary, the data and calibration, the provenance."""

from __future__ import annotations

import math

from stbeamsnet.names import MA, MODEL, label
from stbeamsnet.reporting.inputs import Inputs
from stbeamsnet.reporting.numbers import METRICS, PAPER_TABLE1, fmt
from stbeamsnet.reporting.render import Block, heading, image, table, text


def _metric_cells(m: dict) -> list[str]:
    """Return the Table 2 metrics of one metrics dict as cells."""
    return [fmt(m.get(key), d) for key, _, d, _ in METRICS]


def tuning_section(inputs: Inputs) -> list[Block]:
    """Return the tuning summary: best parameters against Table 1, the held-out score, trials, importance."""
    blocks = [heading("Hyper-parameter tuning")]
    summary = inputs.tuning
    if summary is None:
        return blocks + [
            text(
                "No tuning outputs (`reports/tuning/summary.json`); run the tune stage "
                "(`dvc repro tune`) for this section."
            )
        ]
    counts = summary.get("trials", {})
    blocks.append(
        text(
            f"Study `{summary.get('study')}` on fold `{summary.get('fold')}`: trials score on the "
            "fold's validation missions only; its test mission scores the best configuration once. "
            f"{summary.get('n_trials')} trials requested; run {counts.get('run')}, complete "
            f"{counts.get('complete')}, pruned {counts.get('pruned')}, failed {counts.get('failed')}."
        )
    )
    best = summary.get("best", {})
    params = best.get("params", {})
    model = (inputs.params or {}).get("model", {})
    configured_lr = (inputs.params or {}).get("train", {}).get("lr")
    rows = [[k, str(PAPER_TABLE1[k]), str(model.get(k, "-")), str(params.get(k, "-"))] for k in PAPER_TABLE1]
    rows.append(
        [
            "lr",
            "-",
            str(configured_lr if configured_lr is not None else "-"),
            f"{params['lr']:.4g}" if "lr" in params else "-",
        ]
    )
    blocks += [
        text(f"Best trial {best.get('trial')}, validation loss {fmt(best.get('val_loss'), 5)}."),
        table(["parameter", "Table 1 (paper)", "configured", "best trial"], rows),
    ]
    if inputs.best_params and inputs.best_params.get("overrides"):
        blocks.append(text(f"To train with it: `python -m pipeline.train {inputs.best_params['overrides']}`"))
    heldout = summary.get("heldout")
    if heldout:
        names = {"tuned": f"{label(MODEL)}, best trial", "configured": f"{label(MODEL)}, configured", "ma": label(MA)}
        rows = [[names.get(k, k)] + _metric_cells(m) for k, m in heldout.items()]
        blocks += [
            text(f"Held-out score on test mission `{summary.get('fold')}`:"),
            table(["model"] + [name for _, name, _, _ in METRICS], rows),
        ]
    importance = summary.get("importance")
    if isinstance(importance, dict) and importance:
        blocks.append(table(["parameter", "importance (fANOVA)"], [[k, fmt(v, 3)] for k, v in importance.items()]))
    elif importance:
        blocks.append(text(str(importance)))
    if inputs.trials is not None and len(inputs.trials):
        done = inputs.trials[inputs.trials["state"] == "COMPLETE"].sort_values(["value", "number"]).head(10)
        keys = [k for k in ("alpha", "beta", "D", "h", "ffe", "b", "k", "lr") if k in done.columns]
        rows = [[str(int(r["number"])), fmt(r["value"], 5)] + [_param(r[k]) for k in keys] for _, r in done.iterrows()]
        if rows:
            blocks += [
                text("The best complete trials (from `trials.csv`):"),
                table(["trial", "validation loss"] + keys, rows),
            ]
    names = {"tuning_importance.png": "Hyper-parameter importance.", "tuning_history.png": "Tuning history."}
    return blocks + [image(p, names.get(p.name, p.name)) for p in inputs.tuning_figures]


def _param(value) -> str:
    """Return a hyper-parameter from trials.csv as a cell: integers plain, rates to 4 digits."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.4g}" if isinstance(value, float) and not float(value).is_integer() else str(int(value))


def data_section(inputs: Inputs) -> list[Block]:
    """Return the data summary: missions, durations, samples, noise and outage parameters, calibration."""
    blocks = [heading("Data")]
    summary = inputs.dataset
    if summary is None:
        blocks.append(text("No dataset summary (`data/dataset/summary.json`)."))
    else:
        missions = summary["missions"]
        rows = [
            [
                m["mission"],
                str(m["epochs"]),
                str(m.get("invalid_epochs", 0)),
                fmt(m["duration_s"], 1),
                str(m["samples"]),
                str(m["outage_epochs"]),
                fmt(m["mean_speed_mps"], 3),
            ]
            for m in missions
        ]
        rows.append(
            [
                "all",
                str(sum(m["epochs"] for m in missions)),
                str(sum(m.get("invalid_epochs", 0) for m in missions)),
                fmt(sum(m["duration_s"] for m in missions), 1),
                str(summary["n_samples"]),
                str(summary["n_outage"]),
                "",
            ]
        )
        columns = ["mission", "DVL epochs", "masked DVL epochs", "duration [s]", "samples", "outage epochs"]
        blocks += [table([*columns, "mean speed [m/s]"], rows), *masked_epochs(missions)]
        ds, outage = summary.get("dataset", {}), summary.get("outage", {})
        settings = [
            ["IMU samples per DVL interval", str(summary.get("window"))],
            ["past DVL vectors n", str(ds.get("n_past"))],
            ["trained on", str(ds.get("train_on"))],
        ]
        settings += [[f"noise: {k}", str(v)] for k, v in ds.get("noise", {}).items()]
        settings += [[f"outage: {k}", str(v)] for k, v in outage.items()]
        settings.append(["seed", str(summary.get("seed"))])
        raw = (inputs.params or {}).get("data", {}).get("raw_dir")
        blocks += [text(f"Missions from `{raw}`." if raw else "Missions:"), table(["setting", "value"], settings)]
    blocks.append(heading("Simulated against real logs", level=3))
    cal = inputs.calibration
    if cal is None:
        return blocks + [
            text("No calibration table (`reports/calibration.json`); `python -m pipeline.calibrate` writes it.")
        ]
    rows = [
        [
            f"`{name}`",
            f"{s['real_min']:.4g} .. {s['real_median']:.4g} .. {s['real_max']:.4g}",
            f"{s['sim_min']:.4g} .. {s['sim_median']:.4g} .. {s['sim_max']:.4g}",
            "yes" if s["inside"] else "**no**",
            f"`{s['parameter']}`",
        ]
        for name, s in cal["stats"].items()
    ]
    return blocks + [
        text(
            f"Real: `{cal['real_dir']}`. Simulated: `{cal['sim_dir']}`. Min .. median .. max over "
            f"missions; {cal['inside']} of {cal['n_stats']} simulated medians lie inside the real range."
        ),
        table(["statistic", "real", "simulated", "inside", "parameter"], rows),
    ]


def masked_epochs(missions: list[dict]) -> list[Block]:
    """Return what the masked (invalid) DVL epochs of each mission were and what they cost, if there were any."""
    hit = [m for m in missions if m.get("invalid_epochs")]
    if not hit:
        return [text("No DVL epoch was invalid (NaN, sentinel, zero or jump): nothing was masked.")]
    rows = [
        [
            m["mission"],
            str(m["invalid_epochs"]),
            ", ".join(f"{k} {n}" for k, n in m.get("invalid_by_check", {}).items() if n),
            str(m.get("dropped_samples", "-")),
            str(m.get("dropped_outage_epochs", "-")),
        ]
        for m in hit
    ]
    return [
        text(
            "Masked DVL epochs are invalid measurements (the DVL lost bottom lock: NaN or empty cells, its "
            "invalid-measurement sentinel, a zero vector while moving, a jump no vehicle makes), treated as "
            "real outages: never a target, never a measured past vector, never scored. The windows that "
            "needed them are dropped, so the metrics exclude them."
        ),
        table(["mission", "masked DVL epochs", "by check", "dropped windows", "dropped outage epochs"], rows),
    ]


def provenance_section(values: dict | None) -> list[Block]:
    """Return the provenance table."""
    rows = [[k, f"`{v}`"] for k, v in (values or {}).items()]
    return [heading("Provenance"), table(["", "value"], rows)] if rows else []
