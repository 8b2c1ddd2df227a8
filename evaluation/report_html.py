"""The self-contained HTML report, laid out to read at farm scale (100 envs, several policies):

    per-suite summary   suites x policies, coloured by success, and a bar chart of it (inline SVG)
    policy x env grid   one row per env, grouped by suite, one column per policy, coloured by success,
                        the 95% interval in the cell and the full numbers on hover (title attribute)
    tables              per (policy, env), suite means, paired comparisons, errors; sortable by any
                        column (a small inline script sorts within each suite's group of rows)

Nothing is loaded from elsewhere (no network, no files but the video links), and the page grows
downwards: every table sits in a box that scrolls sideways on its own, so the page never does.
"""
from __future__ import annotations

import html
from collections import defaultdict

from evaluation.report_tables import Comparison, RateRow, Report
from evaluation.suites import suite_of

# Red-yellow-blue (ColorBrewer RdYlBu, lightened): ordered, readable to red-green colour-blind eyes, and
# light enough for black text at every rate.
_RATE_STOPS = ((0.0, (232, 104, 86)), (0.25, (252, 174, 120)), (0.5, (254, 231, 160)),
               (0.75, (171, 209, 230)), (1.0, (104, 152, 206)))
_NO_RATE = "#e4e4e4"
# One colour per policy in the chart (Tableau 10).
_POLICY_COLOURS = ("#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#76b7b2", "#edc948", "#b07aa1", "#ff9da7",
                   "#9c755f", "#bab0ac")
_OPEN_BELOW = 40  # tables longer than this start folded (<details>); the grid above says it at a glance

_STYLE = """body{font-family:system-ui,sans-serif;font-size:14px;margin:1.5em auto;max-width:1200px;
padding:0 1em;color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em}nav a{margin-right:1em}
.box{overflow-x:auto;max-width:100%}
table{border-collapse:collapse;margin:.6em 0;font-size:13px}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:right;white-space:nowrap}
td.l{text-align:left}thead th{text-align:center;white-space:normal;max-width:10em;overflow-wrap:break-word}
table.sortable thead th{cursor:pointer;background:#f3f3f3;user-select:none}
table.sortable thead th:hover{background:#e6e6e6}
th.asc::after{content:" \\25B2";font-size:.7em}th.desc::after{content:" \\25BC";font-size:.7em}
tr.group th{background:#fafafa;text-align:left;font-weight:600;border-top:2px solid #999}
td.c{text-align:center;min-width:6.5em}td.c small{color:#333;font-size:.78em;margin-left:.35em}
td.ins{outline:2px dashed #333;outline-offset:-3px}td.vid{white-space:normal;text-align:left}
.legend{display:flex;align-items:center;gap:.4em 1.2em;font-size:12px;color:#444;flex-wrap:wrap}
.legend>span{white-space:nowrap}
.ramp{display:inline-block;vertical-align:middle;width:160px;height:12px;border:1px solid #aaa}
.swatch{display:inline-block;width:14px;height:12px;border:1px solid #aaa;vertical-align:middle}
.err{color:#a00}.note{color:#555;font-size:13px}summary{cursor:pointer;color:#225}
caption{caption-side:bottom;text-align:left;color:#555;padding:3px 0;font-size:12px}
.row{display:flex;flex-wrap:wrap;gap:1.5em;align-items:flex-start}.row>*{min-width:0}"""

# Sorts a table's rows by the clicked column, within each <tbody> (one per suite), keeping each group's
# heading row first; numbers (data-v, else the text) sort as numbers, n/a last.
_SCRIPT = """(function(){
function key(td){var v=td.getAttribute('data-v');if(v===null)v=td.textContent.trim();
var x=parseFloat(v);return isNaN(x)||String(x)!==String(Number(v))?v.toLowerCase():x;}
function cmp(a,b){var na=typeof a==='number',nb=typeof b==='number';
if(na&&nb)return a-b;if(na)return -1;if(nb)return 1;return a<b?-1:a>b?1:0;}
function sort(table,col,th){var asc=!th.classList.contains('asc');
table.querySelectorAll('thead th').forEach(function(h){h.classList.remove('asc','desc');});
th.classList.add(asc?'asc':'desc');
table.querySelectorAll('tbody').forEach(function(tb){
var rows=Array.prototype.filter.call(tb.rows,function(r){return !r.classList.contains('group');});
rows.sort(function(a,b){var c=cmp(key(a.cells[col]),key(b.cells[col]));return asc?c:-c;});
rows.forEach(function(r){tb.appendChild(r);});});}
document.querySelectorAll('table.sortable').forEach(function(table){
table.querySelectorAll('thead th').forEach(function(th,col){
th.title='sort by '+th.textContent+' (click again to reverse)';th.tabIndex=0;
th.addEventListener('click',function(){sort(table,col,th);});
th.addEventListener('keydown',function(e){if(e.key==='Enter')sort(table,col,th);});});});
})();"""


def rate_colour(rate: float) -> str:
    """Background colour of a success rate in [0, 1] (grey when there is none: every episode an error)."""
    if rate != rate:
        return _NO_RATE
    rate = min(1.0, max(0.0, rate))
    for (x0, c0), (x1, c1) in zip(_RATE_STOPS, _RATE_STOPS[1:]):
        if rate <= x1:
            t = (rate - x0) / (x1 - x0)
            return "#" + "".join(f"{round(a + t * (b - a)):02x}" for a, b in zip(c0, c1))
    return _NO_RATE


def _pct(x: float, digits: int = 1) -> str:
    return "n/a" if x != x else f"{100 * x:.{digits}f}"


def _esc(x) -> str:
    return html.escape(str(x))


def _td(text, value=None, cls: str = "", style: str = "", title: str = "") -> str:
    """One cell; `value` is what the table sorts it by (else its text)."""
    attrs = "".join(f' {k}="{_esc(v)}"' for k, v in (("class", cls), ("style", style), ("title", title),
                                                    ("data-v", value)) if v not in ("", None))
    return f"<td{attrs}>{text}</td>"


def _sort_value(x: float) -> str:
    return "" if x != x else f"{x:.6f}"


def _table(head: list[str], groups: list[tuple[str, list[str]]], caption: str = "", ident: str = "") -> str:
    """A sortable table: one <tbody> per group of rows, each under a heading row (none when it is "")."""
    ident = f' id="{ident}"' if ident else ""
    caption = f"<caption>{caption}</caption>" if caption else ""
    out = [f'<div class="box"><table class="sortable"{ident}>{caption}<thead><tr>'
           + "".join(f"<th>{_esc(h)}</th>" for h in head) + "</tr></thead>"]
    for title, rows in groups:
        heading = f'<tr class="group"><th colspan="{len(head)}">{title}</th></tr>' if title else ""
        out.append("<tbody>" + heading + "\n".join(rows) + "</tbody>")
    return "\n".join(out) + "</table></div>"


def _folded(summary: str, body: str, rows: int) -> str:
    """A long table folded under its summary line (open when it is short)."""
    state = " open" if rows <= _OPEN_BELOW else ""
    return f"<details{state}><summary>{summary}</summary>{body}</details>"


# ---- the per-suite summary and its chart --------------------------------------------------------------
def _suites(report: Report) -> list[str]:
    return sorted({suite_of(r.scope) for r in report.rows})


def _policies(report: Report) -> list[str]:
    return list(dict.fromkeys(r.policy for r in report.rows))


def _rate_cell(row: RateRow | None, what: str) -> str:
    """A grid cell: coloured by the rate, the rate and its 95% interval, every number on hover."""
    if row is None:
        return _td("&ndash;", cls="c", title=f"{what}: not run")
    ci = f"{_pct(row.ci_low, 0)}&ndash;{_pct(row.ci_high, 0)}"
    text = f"{_pct(row.rate, 0)}<small>{ci}</small>"
    errors = row.sim_errors + row.server_errors
    ci_text = f"95% CI {_pct(row.ci_low)}-{_pct(row.ci_high)}"
    if row.envs > 1:  # a suite's mean: its CI is Wilson's on the pooled episodes
        hover = (f"{what}: mean of {row.envs} envs' rates {_pct(row.rate)}%, {ci_text} on the pooled "
                 f"{row.successes}/{row.episodes} successes")
    else:
        hover = f"{what}: {row.successes}/{row.episodes} successes = {_pct(row.rate)}%, {ci_text}"
    hover += f"; mean length {row.mean_length:.1f}"
    if errors:
        text += " !"
        hover += f"; {row.sim_errors} sim error(s), {row.server_errors} server error(s) excluded"
    if row.in_sample:
        text += " &dagger;"
        hover += f"; in-sample: {row.in_sample} of {row.episodes} episodes on training seeds"
    if row.execution != "-":
        hover += f"; execution {row.execution}"
    return _td(text, value=_sort_value(row.rate), cls="c ins" if row.in_sample else "c",
               style=f"background:{rate_colour(row.rate)}", title=hover)


def _suite_summary(report: Report) -> str:
    """Suites (then every env) as rows, policies as columns: the mean per-env success of each."""
    policies = _policies(report)
    means = {(r.policy, r.scope): r for r in report.means}
    envs = defaultdict(set)
    for r in report.rows:
        envs[suite_of(r.scope)].add(r.scope)
    head = ["suite", "envs"] + policies

    def row(label: str, scope: str, n_envs: int) -> str:
        cells = [_td(_esc(label), cls="l"), _td(n_envs)]
        cells += [_rate_cell(means.get((p, scope)), f"{p} on {label}") for p in policies]
        return "<tr>" + "".join(cells) + "</tr>"

    suites = [row(s, f"suite:{s}", len(envs[s])) for s in _suites(report)]
    overall = [row("all envs", "overall", len({r.scope for r in report.rows}))]
    return _table(head, [("", suites), ("", overall)], ident="suite-table")


def suite_chart_svg(report: Report) -> str:
    """Horizontal bars: per suite (and over all envs) one bar per policy, 95% Wilson intervals as whiskers."""
    policies = _policies(report)
    means = {(r.policy, r.scope): r for r in report.means}
    groups = [(s, f"suite:{s}") for s in _suites(report)] + [("all envs", "overall")]
    per_row = 3  # legend entries per line above the plot
    bar, gap, left, plot = 13, 12, 130, 470
    top = 34 + 16 * ((len(policies) - 1) // per_row)
    height = top + len(groups) * (len(policies) * bar + gap) + 8
    x = lambda rate: left + plot * (0 if rate != rate else rate)  # noqa: E731
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{left + plot + 30}" height="{height}" '
           f'viewBox="0 0 {left + plot + 30} {height}" style="max-width:100%;height:auto" font-size="11" '
           'font-family="system-ui,sans-serif" role="img">'
           "<title>Mean success per suite and policy, 95% CI</title>"]
    for tick in range(0, 101, 25):
        out.append(f'<line x1="{x(tick / 100)}" y1="{top - 6}" x2="{x(tick / 100)}" y2="{height - 8}" '
                   f'stroke="#ddd"/><text x="{x(tick / 100)}" y="{top - 9}" text-anchor="middle" '
                   f'fill="#555">{tick}%</text>')
    for i, policy in enumerate(policies):
        lx, ly = left + (i % per_row) * (plot // per_row), 2 + 16 * (i // per_row)
        out.append(f'<rect x="{lx}" y="{ly}" width="10" height="10" fill="{_POLICY_COLOURS[i % 10]}"/>'
                   f'<text x="{lx + 14}" y="{ly + 9}">{_esc(_shorten(policy, 22))}</text>')
    y = top
    for label, scope in groups:
        out.append(f'<text x="{left - 8}" y="{y + len(policies) * bar / 2 + 4}" text-anchor="end">'
                   f'{_esc(label)}</text>')
        for i, policy in enumerate(policies):
            row = means.get((policy, scope))
            if row is not None and row.episodes:
                out.append(_bar(row, y, bar, x, _POLICY_COLOURS[i % 10]))
            y += bar
        y += gap
    return "\n".join(out) + "</svg>"


def _shorten(text: str, chars: int) -> str:
    """`text` cut to fit `chars` characters (with an ellipsis), as a legend entry must."""
    return text if len(text) <= chars else text[:chars - 1] + "\u2026"


def _bar(row: RateRow, y: float, bar: int, x, colour: str) -> str:
    mid = y + bar / 2
    low, high = x(row.ci_low), x(row.ci_high)
    whisker = "".join(f'<line x1="{a:.1f}" y1="{b}" x2="{c:.1f}" y2="{d}" stroke="#222"/>' for a, b, c, d in
                      ((low, mid, high, mid), (low, mid - 3, low, mid + 3), (high, mid - 3, high, mid + 3)))
    return (f"<g><title>{_esc(row.policy)} on {_esc(row.scope)}: {_pct(row.rate)}% (95% CI "
            f"{_pct(row.ci_low)}-{_pct(row.ci_high)}, {row.episodes} episodes)</title>"
            f'<rect x="{x(0)}" y="{y + 1}" width="{x(row.rate) - x(0):.1f}" height="{bar - 2}" '
            f'fill="{colour}"/>{whisker}</g>')


def _legend() -> str:
    stops = ",".join(f"{rate_colour(x / 4)} {25 * x}%" for x in range(5))
    return ('<div class="legend"><span>success: 0% <span class="ramp" style="background:linear-gradient(to '
            f'right,{stops})"></span> 100%</span>'
            f'<span><span class="swatch" style="background:{_NO_RATE}"></span> no valid episode</span>'
            "<span>cell: rate and 95% CI (hover for the counts)</span>"
            "<span>! simulator/server errors excluded</span><span>&dagger; in-sample episodes</span></div>")


# ---- the policy x env grid ----------------------------------------------------------------------------
def _env_grid(report: Report) -> str:
    """Envs as rows grouped by suite, policies as columns; the suite's heading gives its means."""
    policies = _policies(report)
    by_key = {(r.policy, r.scope): r for r in report.rows}
    means = {(r.policy, r.scope): r for r in report.means}
    groups = []
    for suite in _suites(report):
        envs = sorted({r.scope for r in report.rows if suite_of(r.scope) == suite})
        summary = ", ".join(f"{_esc(p)} {_pct(means[(p, f'suite:{suite}')].rate)}%" for p in policies
                            if (p, f"suite:{suite}") in means)
        rows = ["<tr>" + _td(_esc(e.split("/", 1)[-1]), value=e, cls="l", title=e)
                + "".join(_rate_cell(by_key.get((p, e)), f"{p} on {e}") for p in policies) + "</tr>"
                for e in envs]
        groups.append((f"{_esc(suite)} &middot; {len(envs)} env(s) &middot; mean: {summary}", rows))
    return _table(["env"] + policies, groups, ident="env-grid")


# ---- the long tables ----------------------------------------------------------------------------------
_RATE_HEAD = ["policy", "env", "success %", "95% CI", "episodes", "mean length", "sim errors",
              "server errors", "execution"]


def _rate_tr(r: RateRow, with_videos: bool) -> str:
    cells = [_td(_esc(r.policy), cls="l"), _td(_esc(r.label), cls="l"),
             _td(_pct(r.rate), value=_sort_value(r.rate), style=f"background:{rate_colour(r.rate)}"),
             _td(f"{_pct(r.ci_low)}-{_pct(r.ci_high)}", value=_sort_value(r.ci_low)), _td(r.episodes),
             _td(f"{r.mean_length:.1f}"), _td(r.sim_errors), _td(r.server_errors),
             _td(_esc(r.execution), cls="l")]
    if with_videos:
        links = " ".join(f'<a href="{_esc(v)}">{_esc(v.rsplit("/", 1)[-1])}</a>' for v in r.videos)
        cells.append(_td(links, value=len(r.videos), cls="vid"))
    return "<tr>" + "".join(cells) + "</tr>"


def _env_table(report: Report) -> str:
    """Every (policy, env) row, grouped by suite, env by env."""
    groups = []
    for suite in _suites(report):
        mine = sorted((r for r in report.rows if suite_of(r.scope) == suite), key=lambda r: r.scope)
        groups.append((_esc(suite), [_rate_tr(r, with_videos=True) for r in mine]))
    body = _table(_RATE_HEAD + ["videos"], groups, ident="rate-table")
    return _folded(f"{len(report.rows)} rows (policy x env)", body, len(report.rows))


def _means_table(report: Report) -> str:
    by_policy = defaultdict(list)
    for r in report.means:
        by_policy[r.policy].append(_rate_tr(r, with_videos=False))
    head = ["policy", "scope"] + _RATE_HEAD[2:]
    return _table(head, [("", rows) for rows in by_policy.values()])


def _comparison_tr(c: Comparison) -> str:
    r = c.result
    a_rate = r.a_successes / r.n if r.n else float("nan")
    b_rate = r.b_successes / r.n if r.n else float("nan")
    p = f"{r.p_value:.3g}{' *' if r.significant else ''}"
    cells = [_td(_esc(c.a), cls="l"), _td(_esc(c.b), cls="l"), _td(_esc(c.scope), cls="l"), _td(r.n),
             _td(_pct(a_rate), value=_sort_value(a_rate)), _td(_pct(b_rate), value=_sort_value(b_rate)),
             _td(f"{100 * r.difference:+.1f}", value=f"{r.difference:.6f}"),
             _td(f"{100 * r.ci_low:+.1f} to {100 * r.ci_high:+.1f}", value=f"{r.ci_low:.6f}"),
             _td(f"<b>{p}</b>" if r.significant else p, value=f"{r.p_value:.6g}")]
    return "<tr>" + "".join(cells) + "</tr>"


def _comparison_tables(report: Report) -> str:
    """Each pair of policies per suite and over all envs first (open), then per env grouped by suite
    (folded when long)."""
    if not report.comparisons:
        return ""
    head = ["A", "B", "scope", "pairs", "A %", "B %", "A - B (pts)", "95% CI", "McNemar p"]
    caption = "Newcombe paired score CI; exact McNemar test on the discordant seeds (* p &lt; 0.05)"
    overall = report.suite_comparisons + [c for c in report.comparisons if c.scope == "all envs"]
    per_env = [c for c in report.comparisons if c.scope != "all envs"]
    pairs = list(dict.fromkeys((c.a, c.b) for c in overall))
    by_pair = [(f"{_esc(a)} &minus; {_esc(b)}", [_comparison_tr(c) for c in overall if (c.a, c.b) == (a, b)])
               for a, b in pairs]
    out = ['<h2 id="pairs">Paired comparisons (same seeds)</h2>', _table(head, by_pair, caption)]
    groups = [(_esc(s), [_comparison_tr(c) for c in per_env if suite_of(c.scope) == s])
              for s in sorted({suite_of(c.scope) for c in per_env})]
    out.append(_folded(f"{len(per_env)} per-env comparisons", _table(head, groups, caption), len(per_env)))
    return "\n".join(out)


def _errors_table(report: Report) -> str:
    note = f"<p>{_esc(report.batch_rerun_note())}</p>" if report.batch_reruns else ""
    if not report.errors:
        return note
    rows = []
    for e in report.errors:
        why = e.error or "; ".join(e.retry_reasons)
        rows.append("<tr class='err'>" + "".join(
            _td(_esc(x), cls="l" if i in (0, 1, 3, 5) else "") for i, x in
            enumerate((e.policy, e.env, e.seed, e.status, e.retries, why[:300]))) + "</tr>")
    table = _table(["policy", "env", "seed", "status", "retries", "error"], [("", rows)])
    return ('<h2 id="errors">Errors and retries</h2>' + _folded(f"{len(rows)} episode(s)", table, len(rows))
            + note)


def _headline(report: Report) -> str:
    envs = {r.scope for r in report.rows}
    episodes = sum(r.episodes for r in report.rows)
    errors = sum(r.sim_errors + r.server_errors for r in report.rows)
    text = (f"{len(_policies(report))} policies, {len(envs)} envs in {len(_suites(report))} suites, "
            f"{episodes} episodes")
    if errors:
        text += f", <span class='err'>{errors} simulator/server errors (excluded)</span>"
    return f"<p>{text}</p>"


def render_html(report: Report) -> str:
    """One HTML page with no external resources (videos are relative links into the run directory)."""
    nav = ("<nav><a href='#suites'>suites</a><a href='#grid'>policy x env</a><a href='#rates'>per env</a>"
           "<a href='#means'>means</a>" + ("<a href='#pairs'>paired</a>" if report.comparisons else "")
           + ("<a href='#errors'>errors</a>" if report.errors else "") + "</nav>")
    in_sample = f"<p class='note'>{_esc(report.in_sample_note())}</p>" if report.in_sample_note() else ""
    return "\n".join([
        "<!doctype html><html><head><meta charset='utf-8'>"
        "<meta name='viewport' content='width=device-width,initial-scale=1'>"
        "<title>HPT Sim Farm evaluation</title>",
        f"<style>{_STYLE}</style></head><body><h1>Evaluation report</h1>", _headline(report), nav,
        "<h2 id='suites'>Per suite</h2>",
        "<p class='note'>Mean of per-env success rates; CI: Wilson on the pooled episodes. A suite is a "
        "simulator family.</p>", _legend(),
        f"<div class='row'>{_suite_summary(report)}<div class='box'>{suite_chart_svg(report)}</div></div>",
        "<h2 id='grid'>Success per policy and env</h2>", _legend(), _env_grid(report), in_sample,
        "<h2 id='rates'>Success rate per policy and env</h2>",
        "<p class='note'>Simulator and policy-server errors are excluded from success rates; policy errors "
        "count as failures. 95% CI: Wilson score interval. Click a column to sort (within each suite).</p>",
        _env_table(report),
        "<h2 id='means'>Suite and overall means</h2>", _means_table(report),
        _comparison_tables(report), _errors_table(report),
        f"<script>{_SCRIPT}</script></body></html>",
    ])
