"""The report's "How sure is this" section and headline: each method's margin over MA across the test
missions (a t-interval, sign-flip p), its RMSE and margin over MA with their 95 % confidence intervals and
the Diebold-Mariano p-values within missions, per fold and pooled (metrics.json's verdict)."""

from __future__ import annotations

from pathlib import Path

from stbeamsnet.names import MA, MODEL, NETWORKS, ORACLE, label
from stbeamsnet.reporting.numbers import GAIN_DECIMALS, RATIO_DECIMALS, fmt, methods
from stbeamsnet.reporting.render import Block, heading, image, table, text

P_DECIMALS = 3


def ci(pair: list[float], decimals: int) -> str:
    """Return a confidence interval as 'low .. high'."""
    return f"{fmt(pair[0], decimals)} .. {fmt(pair[1], decimals)}"


def p_value(p: float) -> str:
    """Return a p-value cell: three decimals, '< 0.001' below that."""
    return "< 0.001" if p == p and p < 0.001 else fmt(p, P_DECIMALS)


def across(v: dict) -> str:
    """Return a network's margin over MA across the test missions, for the headline ('' for an old metrics.json)."""
    a = v.get("across_missions")
    if not a:
        return ""
    return (
        f"{fmt(a['mean_pct'], GAIN_DECIMALS)} % better than MA on average over {a['missions']} test missions "
        f"(95 % t-interval {ci(a['t_ci'], GAIN_DECIMALS)}, sign-flip p {p_value(a['sign_flip_p'])}), "
        f"better than MA on {a['better']} of {a['missions']} missions. Pooled: "
    )


def headline(metrics: dict) -> list[Block]:
    """Return the verdict's opening lines: each network's margin over MA across the test missions, then its
    pooled RMSE and margin over MA with their CIs."""
    verdict = metrics.get("verdict")
    if not verdict:
        return []
    overall, settings = verdict["overall"], verdict["settings"]
    lines = []
    for m in [m for m in NETWORKS if m in overall]:
        v = overall[m]
        lines.append(
            f"**{label(m)}: {across(v)}RMSE {fmt(v['rmse'], 4)} m/s (95 % CI {ci(v['rmse_ci'], 4)}), "
            f"{fmt(v['vs_ma_pct'], GAIN_DECIMALS)} % better than MA (95 % CI {ci(v['vs_ma_ci'], GAIN_DECIMALS)}), "
            f"{fmt(v['x_oracle'], RATIO_DECIMALS)} x the noise floor; Diebold-Mariano p within missions "
            f"{p_value(v['dm_p'])}.**"
        )
    seeds = len(overall[MODEL]["per_seed_rmse"]) if MODEL in overall else 0
    lines.append(
        f"Over {settings['noise_draws']} DVL noise draws per outage epoch and {seeds} training seeds; "
        f"MA {fmt(overall[MA]['rmse'], 4)} m/s, the oracle {fmt(overall.get(ORACLE, {}).get('rmse'), 4)} m/s "
        '(section "How sure is this").'
    )
    protocol = metrics.get("paper_protocol", {}).get("overall", {})
    if MODEL in protocol and MA in protocol:
        gain = 100 * (1 - protocol[MODEL]["rmse"] / protocol[MA]["rmse"])
        lines.append(
            f"The paper's protocol alone (noise draw 0, the first seed): {label(MODEL)} "
            f"{fmt(protocol[MODEL]['rmse'], 4)} m/s against MA {fmt(protocol[MA]['rmse'], 4)} m/s, "
            f"{fmt(gain, GAIN_DECIMALS)} %."
        )
    return [text(line) for line in lines]


def section(metrics: dict, figure: Path | None) -> list[Block]:
    """Return the "How sure is this" section: the pooled table, the per-fold figure and table."""
    blocks = [heading("How sure is this")]
    verdict = metrics.get("verdict")
    if not verdict:
        return blocks + [text("No verdict in `reports/metrics.json`; rerun the evaluate stage (`dvc repro evaluate`).")]
    overall, settings = verdict["overall"], verdict["settings"]
    blocks.append(
        text(
            f"Every number pools the outage epochs of the test missions under {settings['noise_draws']} DVL noise "
            "draws (draw 0 is the paper's protocol), a network's training seeds one after the other. The 95 % "
            f"confidence intervals come from a cluster bootstrap ({settings['bootstrap']} resamples) over the "
            "missions and, for a network, over its seeds as well; a fold's intervals resample blocks of "
            f"{settings['block_epochs']} consecutive outage epochs. The Diebold-Mariano test compares a method's "
            "squared speed error with MA's at every outage epoch (the mean over draws and seeds), with a "
            "Newey-West variance within each mission; p is two-sided. With few missions an interval is as wide "
            "as the missions differ from one another, and a percentile bootstrap over few clusters is, if "
            "anything, too narrow. Its units being outage epochs, the Diebold-Mariano p says how sure the "
            "missions seen are, not how a new mission will go. For that the units are the test missions, one "
            "improvement over MA each: the Student-t interval of their mean and the two-sided sign-flip test of "
            "mean 0, exact over every sign pattern up to 12 missions, where its p cannot fall below 2 / 2^n "
            "with n missions."
        )
    )
    names = [m for m in methods(metrics) if m in overall]
    rows = []
    for m in names:
        v = overall[m]
        seeds = ", ".join(fmt(r, 4) for r in v["per_seed_rmse"]) if len(v["per_seed_rmse"]) > 1 else ""
        reference = m in (MA, ORACLE)
        missions = v.get("across_missions")  # absent for MA, and in a metrics.json from before it existed
        rows.append(
            [
                label(m),
                fmt(v["rmse"], 4),
                ci(v["rmse_ci"], 4),
                "" if m == MA else fmt(v["vs_ma_pct"], GAIN_DECIMALS),
                "" if m == MA else ci(v["vs_ma_ci"], GAIN_DECIMALS),
                ci(missions["t_ci"], GAIN_DECIMALS) if missions else "",
                p_value(missions["sign_flip_p"]) if missions else "",
                fmt(v["x_oracle"], RATIO_DECIMALS),
                "" if reference else fmt(v["dm_stat"], 2),
                "" if reference else p_value(v["dm_p"]),
                seeds,
            ]
        )
    blocks.append(
        table(
            [
                "method",
                "RMSE [m/s]",
                "RMSE 95 % CI",
                "vs MA [%]",
                "vs MA 95 % CI",
                "vs MA across missions 95 % t-interval",
                "sign-flip p across missions",
                "x oracle",
                "DM statistic within missions",
                "DM p within missions",
                "RMSE of each seed [m/s]",
            ],
            rows,
        )
    )
    if figure is not None:
        blocks.append(image(figure, "Improvement over MA on each test mission, with its 95 % confidence interval."))
    shown = [m for m in NETWORKS if m in overall]
    header = ["test mission"]
    for m in shown:
        header += [f"{label(m)} vs MA [%]", f"{label(m)} 95 % CI", f"{label(m)} DM p"]
    rows = []
    for fold, per_method in verdict["folds"].items():
        row = [fold]
        for m in shown:
            v = per_method[m]
            row += [fmt(v["vs_ma_pct"], GAIN_DECIMALS), ci(v["vs_ma_ci"], GAIN_DECIMALS), p_value(v["dm_p"])]
        rows.append(row)
    return blocks + [table(header, rows)]


def fold_gains(metrics: dict) -> dict[str, dict[str, tuple[float, float, float]]]:
    """Return {network: {fold: (improvement over MA, CI low, CI high)}} for the per-fold figure."""
    verdict = metrics.get("verdict") or {}
    out = {}
    for m in NETWORKS:
        values = {f: v[m] for f, v in verdict.get("folds", {}).items() if m in v}
        if values:
            out[m] = {f: (v["vs_ma_pct"], *v["vs_ma_ci"]) for f, v in values.items()}
    return out
