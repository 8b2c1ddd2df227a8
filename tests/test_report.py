"""The report's formats on records written by the results store: the import shape of its modules, the
HTML page's scaled view (suite summaries, policy x env grid, sortable grouped tables)."""
import ast
import csv
import os
import random
import re
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

import envs
import evaluation
from evaluation.records import OK, SIM_ERROR, EpisodeRecord
from evaluation.report import build_report, write_report
from evaluation.report_html import rate_colour
from evaluation.store import ResultsStore, read_records
from evaluation.suites import suite_of

EVALUATION = Path(evaluation.__file__).parent


def _imports_of(module: str) -> set[str]:
    """The evaluation.* modules `module` imports anywhere in its source (function-level imports too)."""
    tree = ast.parse((EVALUATION / f"{module.split('.', 1)[1]}.py").read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return {n for n in names if n.startswith("evaluation.") and (EVALUATION / f"{n[11:]}.py").exists()}


def test_the_report_modules_import_each_other_without_a_cycle():
    path: list[str] = []

    def visit(module: str) -> None:
        assert module not in path, "import cycle: " + " -> ".join(path[path.index(module):] + [module])
        path.append(module)
        for dep in sorted(_imports_of(module)):
            visit(dep)
        path.pop()

    visit("evaluation.report")
    assert "evaluation.report" not in _imports_of("evaluation.report_html")


# ---- a farm-scale run: 100 envs of the registry, 3 policies ------------------------------------------
CHROMIUM = Path("/usr/bin/chromium")
needs_chromium = pytest.mark.skipif(
    not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin/chromium to render the page "
    "(`make setup` installs it: scripts/install-system.sh)")
POLICIES = {"hpt-base": "replan:4", "expert": None, "random": None}  # name -> execution mode
EPISODES = 8


def _env_ids() -> list[str]:
    """Up to 100 env ids of the registry (all of them when it holds fewer)."""
    return sorted(spec.id for spec in envs.all_specs())[:100]


def _settings(policies: list[str]) -> dict:
    """run.json's settings as `farm eval` writes them (the report reads only the records)."""
    return {"base_seed": 1000000, "max_steps": None, "image_size": 64, "render_images": False,
            "env_options": {}, "policies": {p: {"kind": "expert"} for p in policies}}


def _farm_run(out: Path) -> list[str]:
    """A run directory as `farm eval` leaves it: records of every policy on each env, written by the
    results store, with sim errors, an in-sample episode and video links among them; returns the env ids."""
    ids = _env_ids()
    rng = random.Random(0)
    records = []
    for i, env in enumerate(ids):
        chance = {"hpt-base": rng.random(), "expert": rng.uniform(0.5, 1.0), "random": rng.uniform(0.0, 0.2)}
        for policy, execution in POLICIES.items():
            for k in range(EPISODES):
                status = SIM_ERROR if (i, k) == (3, 5) else OK
                video = f"videos/{policy}/{env.replace('/', '__')}/ep0000-seed1000000.mp4" if not k else None
                records.append(EpisodeRecord(
                    policy=policy, env=env, seed=1000000 + k, episode=k, status=status,
                    success=rng.random() < chance[policy] if status == OK else None, episode_return=0.0,
                    length=rng.randint(20, 200), wall_time_s=0.1, worker="w0", execution=execution,
                    video=video,
                    in_sample=(i, k) == (1, 0) if policy == "hpt-base" else False))
    with ResultsStore(out, _settings(list(POLICIES))) as store:
        store.append_group(records)
    write_report(out)
    return ids


@pytest.fixture(scope="module")
def farm_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("farm-run")
    return out, _farm_run(out)


def test_a_farm_scale_report_keeps_every_format_and_groups_envs_by_suite(farm_run):
    out, ids = farm_run
    page = (out / "report.html").read_text()
    suites = sorted({suite_of(e) for e in ids})
    grid = page[page.index('id="env-grid"'):]
    grid = grid[:grid.index("</table>")]
    assert grid.count("<tbody>") == len(suites) and grid.count('class="group"') == len(suites)
    for suite in suites:  # each suite's heading, then its envs
        assert f"{suite} &middot; {sum(suite_of(e) == suite for e in ids)} env(s)" in grid
    for env in ids:
        hover = rf'title="[^"]* on {re.escape(env)}: \d+/\d+ successes = [\d.]+%, 95% CI [\d.]+-[\d.]+'
        cells = re.findall(hover, grid)
        assert len(cells) == len(POLICIES), env  # every policy's rate with its interval on hover
    assert "(in-sample: 1 of 8 episodes)" in page and "&dagger;" in grid
    assert "<th>execution</th>" in page and "replan:4" in page and "Paired comparisons" in page
    assert "<svg" in page and "src=" not in page and "<link" not in page  # self-contained
    assert set(re.findall(r"https?://[^\s\"']+", page)) <= {"http://www.w3.org/2000/svg"}  # a namespace
    assert 'href="videos/expert/' in page
    rows = list(csv.DictReader((out / "report.csv").open()))
    assert sum(r["level"] == "env" for r in rows) == len(ids) * len(POLICIES)
    assert {r["scope"] for r in rows if r["level"] == "mean"} == {f"suite:{s}" for s in suites} | {"overall"}
    md = (out / "report.md").read_text()
    assert md.count("| all envs |") == 3 and "| replan:4 |" in md


def _chromium(tmp_path: Path, *args: str) -> str:
    done = subprocess.run(
        [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={tmp_path / 'chromium-profile'}", *args],
        capture_output=True, text=True, timeout=90, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


# Run after the page's own script: unfold every table, click the grid's first policy column (sort), and
# write what the browser measured into the DOM that --dump-dom prints.
_PROBE = """<script>
document.querySelectorAll('details').forEach(function(d){d.open=true;});
var b=document.body;
b.setAttribute('data-scroll-width',document.documentElement.scrollWidth);
b.setAttribute('data-client-width',document.documentElement.clientWidth);
var grid=document.getElementById('env-grid');grid.querySelectorAll('thead th')[1].click();
var rows=Array.prototype.filter.call(grid.tBodies[0].rows,
  function(r){return !r.classList.contains('group');});
b.setAttribute('data-sorted',rows.map(function(r){return r.cells[1].getAttribute('data-v');}).join(','));
</script></body>"""


@needs_chromium
@pytest.mark.parametrize("width", [1400, 760])
def test_the_page_does_not_overflow_sideways_and_sorts_in_a_browser(farm_run, tmp_path, width):
    out, ids = farm_run
    probe = out / f"probe-{width}.html"
    probe.write_text((out / "report.html").read_text().replace("</body>", _PROBE))
    dom = _chromium(tmp_path, f"--window-size={width},1000", "--dump-dom", probe.as_uri())
    body = re.search(r"<body[^>]*>", dom).group(0)
    measured = dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body))
    assert int(measured["scroll-width"]) <= int(measured["client-width"]) <= width, measured
    first_suite = sorted({suite_of(e) for e in ids})[0]
    rates = [float(v) for v in measured["sorted"].split(",")]
    assert len(rates) == sum(suite_of(e) == first_suite for e in ids) and rates == sorted(rates)


@needs_chromium
def test_a_screenshot_of_the_page_shows_the_suite_summary(farm_run, tmp_path):
    """The first screen shows the coloured suite summary; REPORT_SCREENSHOT=path keeps the picture
    (docs/report-100-envs.png was made so)."""
    out, _ = farm_run
    png = tmp_path / "report.png"
    _chromium(tmp_path, "--window-size=1400,1000", f"--screenshot={png}", (out / "report.html").as_uri())
    image = Image.open(png).convert("RGB")
    assert image.size == (1400, 1000)
    colours = {rate_colour(r.rate) for r in build_report(read_records(out)).means}
    seen = {"#%02x%02x%02x" % px for _, px in image.getcolors(maxcolors=1 << 20)}
    assert colours <= seen  # every suite cell painted in its rate's colour
    if os.environ.get("REPORT_SCREENSHOT"):
        image.save(os.environ["REPORT_SCREENSHOT"], optimize=True)


def test_pairs_of_policies_are_compared_per_suite_on_the_seeds_both_ran(farm_run):
    out, ids = farm_run
    records = read_records(out)
    report = build_report(records)
    won = {(r.policy, r.env, r.seed): bool(r.success) for r in records if r.counts_for_policy}
    suites = sorted({suite_of(e) for e in ids})
    pairs = [(c.a, c.b) for c in report.comparisons if c.scope == "all envs"]
    assert [(c.a, c.b, c.scope) for c in report.suite_comparisons] == [
        (a, b, f"suite:{s}") for a, b in pairs for s in suites]
    for c in report.suite_comparisons:
        keys = [(e, s) for (p, e, s) in won
                if p == c.a and (c.b, e, s) in won and f"suite:{suite_of(e)}" == c.scope]
        diff = sum(won[(c.a, *k)] - won[(c.b, *k)] for k in keys) / len(keys)
        assert (c.result.n, c.result.difference) == (len(keys), pytest.approx(diff))
        assert c.result.ci_low <= c.result.difference <= c.result.ci_high
    page = (out / "report.html").read_text()
    summary = page[page.index('id="pairs"'):page.index("per-env comparisons")]
    assert summary.count("&minus;") == len(pairs) and summary.count("suite:") == len(pairs) * len(suites)


def test_a_policy_alone_and_an_env_of_only_errors_render(tmp_path):
    env = _env_ids()[0]
    records = [EpisodeRecord(policy="expert", env=env, seed=k, episode=k, status=SIM_ERROR, success=None,
                             episode_return=0.0, length=0, wall_time_s=0.1, worker="w0", error="segfault")
               for k in range(3)]
    with ResultsStore(tmp_path, _settings(["expert"])) as store:
        store.append_group(records)
    page = write_report(tmp_path)["html"].read_text()
    grid = page[page.index('id="env-grid"'):]
    assert "n/a<small>" in grid and "background:#e4e4e4" in grid and "0/0 successes" in grid
    assert "Paired comparisons" not in page and "segfault" in page


def test_reading_and_reporting_results_imports_no_ray():
    """`farm report` reads a run's records and writes its report without paying for Ray (seconds of
    import), which only running an evaluation needs."""
    code = ("import sys, evaluation, evaluation.report, evaluation.store\n"
            "evaluation.write_report, evaluation.read_records\n"
            "print(sorted(m for m in ('ray', 'torch') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["[]"], out.stdout
