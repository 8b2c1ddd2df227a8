"""The self-contained HTML report: tables, a bar chart with Wilson error bars (inline SVG), video links."""
from __future__ import annotations

import html
import io

from evaluation.report_tables import RateRow, Report

_STYLE = """body{font-family:system-ui,sans-serif;margin:2em;max-width:1100px}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:4px 8px;text-align:right}
td:nth-child(-n+2),th:nth-child(-n+2){text-align:left}caption{text-align:left;color:#555;padding:4px 0}
.err{color:#a00}"""


def bar_chart_svg(rows: list[RateRow]) -> str:
    """Grouped bars: one group per env, one bar per policy, 95% Wilson intervals as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    envs = list(dict.fromkeys(r.scope for r in rows))
    policies = list(dict.fromkeys(r.policy for r in rows))
    width = 0.8 / max(1, len(policies))
    fig, ax = plt.subplots(figsize=(max(5.0, 1.4 * len(envs) + 2), 3.6))
    for i, policy in enumerate(policies):
        mine = {r.scope: r for r in rows if r.policy == policy}
        x = np.arange(len(envs)) + (i - (len(policies) - 1) / 2) * width
        rate = np.array([100 * mine[e].rate if e in mine and mine[e].episodes else 0.0 for e in envs])
        low = np.array([100 * mine[e].ci_low if e in mine else 0.0 for e in envs])
        high = np.array([100 * mine[e].ci_high if e in mine else 0.0 for e in envs])
        ax.bar(x, rate, width, label=policy,
               yerr=np.vstack([np.maximum(rate - low, 0), np.maximum(high - rate, 0)]), capsize=3)
    ax.set_xticks(np.arange(len(envs)), envs, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("success % (95% Wilson CI)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.StringIO()
    fig.savefig(buf, format="svg")
    plt.close(fig)
    svg = buf.getvalue()
    return svg[svg.index("<svg"):]  # drop the XML prolog: the SVG is inlined in the page


def _rate_table(rows: list[RateRow], scope_title: str, with_videos: bool) -> str:
    head = ["policy", scope_title, "success %", "95% CI", "episodes", "mean length", "sim errors", "server errors",
            "execution"]
    if with_videos:
        head.append("videos")
    out = ["<table><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>"]
    for r in rows:
        cells = [r.policy, r.label, f"{100 * r.rate:.1f}", f"{100 * r.ci_low:.1f}-{100 * r.ci_high:.1f}",
                 str(r.episodes), f"{r.mean_length:.1f}", str(r.sim_errors), str(r.server_errors), r.execution]
        tds = "".join(f"<td>{html.escape(c)}</td>" for c in cells)
        if with_videos:
            links = " ".join(f'<a href="{html.escape(v)}">{html.escape(v.rsplit("/", 1)[-1])}</a>' for v in r.videos)
            tds += f"<td>{links}</td>"
        out.append(f"<tr>{tds}</tr>")
    return "\n".join(out) + "</table>"


def _comparison_table(report: Report) -> str:
    if not report.comparisons:
        return ""
    head = ["A", "B", "env", "pairs", "A - B (pts)", "95% CI", "McNemar p"]
    out = ["<h2>Paired comparisons (same seeds)</h2><table><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>"]
    for c in report.comparisons:
        r = c.result
        cells = [c.a, c.b, c.scope, str(r.n), f"{100 * r.difference:+.1f}",
                 f"{100 * r.ci_low:+.1f} to {100 * r.ci_high:+.1f}", f"{r.p_value:.3g}{' *' if r.significant else ''}"]
        out.append("<tr>" + "".join(f"<td>{html.escape(x)}</td>" for x in cells) + "</tr>")
    return "\n".join(out) + "<caption>Newcombe paired score CI; exact McNemar test (* p &lt; 0.05)</caption></table>"


def _errors_table(report: Report) -> str:
    note = f"<p>{html.escape(report.batch_rerun_note())}</p>" if report.batch_reruns else ""
    if not report.errors:
        return note
    out = ["<h2>Errors and retries</h2><table><tr><th>policy</th><th>env</th><th>seed</th><th>status</th>"
           "<th>retries</th><th>error</th></tr>"]
    for e in report.errors:
        why = e.error or "; ".join(e.retry_reasons)
        out.append("<tr class='err'>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in
                   (e.policy, e.env, e.seed, e.status, e.retries, why[:300])) + "</tr>")
    return "\n".join(out) + "</table>" + note


def render_html(report: Report) -> str:
    """One HTML page with no external resources (videos are relative links into the run directory)."""
    return "\n".join([
        "<!doctype html><html><head><meta charset='utf-8'><title>HPT Sim Farm evaluation</title>",
        f"<style>{_STYLE}</style></head><body><h1>Evaluation report</h1>",
        bar_chart_svg(report.rows),
        "<h2>Success rate per policy and env</h2>", _rate_table(report.rows, "env", with_videos=True),
        "<p>Simulator errors are excluded from success rates; policy errors count as failures.</p>",
        f"<p>{html.escape(report.in_sample_note())}</p>" if report.in_sample_note() else "",
        "<h2>Suite and overall means</h2>", _rate_table(report.means, "scope", with_videos=False),
        _comparison_table(report), _errors_table(report), "</body></html>",
    ])
