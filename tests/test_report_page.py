"""The report page: findings first with the numbers the tables hold, figures that render, the
inputs collapsed; checked in headless Chromium where the machine has it (``.ci/run`` installs
Debian's), and always with an HTML parser.

References: the report's own tables (the numbers the findings must repeat) and the run's
signals (the convergence time, recomputed here from theta and theta0 directly).
"""

from __future__ import annotations

import base64
import dataclasses
import re
import shutil
import struct
from html.parser import HTMLParser

import numpy as np
import pytest

import ffopt
from ffopt.reporting.data import from_result
from ffopt.reporting.findings import CONVERGENCE_TOLERANCE, sweep_findings
from ffopt.result_tables import cell_percent, percent_text
from tests.conftest import PAPER, ROOT

CONFIGS = ROOT / "configs"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("page")
    clean = ffopt.simulate(PAPER, {"tasks": 3, "name": "online-noise-free"}, out=d / "c.h5")
    noisy = ffopt.simulate(PAPER, {"tasks": 3, "name": "online-noisy", "noise.variance": 1e-13},
                           out=d / "n.h5")  # fmt: skip
    batch = ffopt.sweep_noise(CONFIGS / "paper_bias_sweep.yaml", [1e-14, 1e-13, 1e-12], 8,
                              {"tasks": 2}, jobs=1, out=d / "s.h5")  # fmt: skip
    iv = ffopt.sweep_noise(CONFIGS / "paper_bias_sweep.yaml", [1e-14, 1e-13, 1e-12], 8,
                           {"tasks": 2, "estimator.method": "iv", "name": "bias-sweep-iv"},
                           jobs=1, out=d / "iv.h5")  # fmt: skip
    param = ffopt.sweep_param(PAPER, "estimator.forgetting", [0.99, 1.0], 4,
                              {"tasks": 2, "noise.variance": 1e-13}, jobs=1,
                              out=d / "p.h5")  # fmt: skip
    return {"clean": clean, "noisy": noisy, "batch": batch, "iv": iv, "param": param, "dir": d}


@pytest.fixture(scope="module")
def report(inputs):
    items = [inputs[k] for k in ("clean", "noisy", "batch", "iv", "param")]
    return ffopt.report(items, inputs["dir"] / "report")


def _convergence_time(run) -> float:
    """Independent of Run.convergence_time: the first sample after the last one outside."""
    theta, truth = run.signals.theta[:, 0], run.model.theta_true[0]
    outside = np.flatnonzero(np.abs(theta - truth) > CONVERGENCE_TOLERANCE * abs(truth))
    if outside.size and outside[-1] == theta.size - 1:
        return np.nan
    return 0.0 if outside.size == 0 else float(run.signals.t[outside[-1] + 1])


def test_run_findings_state_the_numbers_of_the_task_tables(inputs, report):
    tables = {t.title.split(":")[0]: t for t in report.tables}
    for key in ("clean", "noisy"):
        run = inputs[key]
        finding = next(f for f in report.findings if f.subject == run.name)
        text = " ".join(finding.sentences)
        rows = tables[run.name].rows
        task, theta, theta0, bias, rms, _ = rows[-1]
        assert f"after task {task}:" in text
        pct = percent_text(run.tasks.theta[-1, 0], float(theta0))  # the table's value, in %
        assert float(pct.split()[0]) == pytest.approx(100 * float(bias), rel=1e-3)
        assert f"acceleration {theta} against θ0 {theta0} (relative bias {pct})" in text
        assert f"last task: {rms} m (task 1: {rows[0][4]} m)" in text
        expected = _convergence_time(run)
        if np.isnan(expected):
            assert "not within 1 % of θ0 at the end of the run" in text
        else:
            assert f"from t = {expected:.4g} s on" in text
    # the noise-free run converges within its first task, the noisy one never does (biased)
    assert not np.isnan(_convergence_time(inputs["clean"]))
    assert np.isnan(_convergence_time(inputs["noisy"]))


def _number(cell: str) -> float:
    return float(cell.split()[0])


def test_sweep_findings_state_the_bias_range_of_the_sweep_table(inputs, report):
    for key, prefix in (("batch", "noise variance "), ("param", "estimator.forgetting = ")):
        sweep = inputs[key]
        finding = next(f for f in report.findings if f.subject == sweep.name and
                       f.kind == "sweep" and prefix.strip() in " ".join(f.sentences))  # fmt: skip
        text = " ".join(finding.sentences)
        table = next(t for t in report.tables if t.title.startswith(f"{sweep.name}:") and
                     t.columns[0] in ("noise variance [m²]", sweep.parameter))  # fmt: skip
        bias_cells = [(row[0], row[4]) for row in table.rows]  # (point, MC bias)
        low = min(bias_cells, key=lambda c: _number(c[1]))
        high = max(bias_cells, key=lambda c: _number(c[1]))
        labels = [str(v) for v in sweep.labels]
        i, j = labels.index(low[0]), labels.index(high[0])
        pct = [percent_text(sweep.mean[k, -1, 0], sweep.reference[k, -1, 0]) for k in (i, j)]
        assert f"from {pct[0]} ({prefix}{low[0]}) to {pct[1]} ({prefix}{high[0]})" in text
        assert f"{sweep.values.size} " in finding.sentences[0]
        assert f"× {sweep.realizations} realizations" in finding.sentences[0]


def test_the_theory_is_reported_where_it_applies_and_where_it_disagrees(inputs, report):
    batch, param = inputs["batch"], inputs["param"]
    text = " ".join(next(f for f in report.findings if f.subject == batch.name).sentences)
    lo, hi = batch.mean_interval[:, -1, 0, 0], batch.mean_interval[:, -1, 0, 1]
    theory = batch.theory[:, -1, 0]
    assert np.all((lo <= theory) & (theory <= hi))  # the data: theory inside at every level
    assert "within the 99.7 % interval of the Monte Carlo mean after task 2 at every point" in text
    online = " ".join(next(f for f in report.findings if f.subject == param.name).sentences)
    assert "No bias theory applies" in online  # online RLS: no theory
    # a theory moved out of the interval at the second level is named with its numbers
    moved = batch.theory.copy()
    moved[1, -1, 0] = batch.mean_interval[1, -1, 0, 1] + 1e-3
    wrong = from_result(dataclasses.replace(batch, arrays={**batch.arrays, "theory": moved}))
    sentence = sweep_findings(wrong).sentences[-1]
    assert "outside the 99.7 % interval" in sentence and "at 1 of 3 points" in sentence
    assert f"noise variance 1e-13 (acceleration: theory {moved[1, -1, 0]:.7g}" in sentence


def test_the_comparison_of_methods_states_the_cells_of_its_table(inputs, report):
    finding = next(f for f in report.findings if f.kind == "comparison")
    assert finding.subject == f"{inputs['batch'].name} vs {inputs['iv'].name}"
    table = next(t for t in report.tables if t.columns[:2] == ["noise variance [m²]", "method"])
    text = " ".join(finding.sentences)
    for label, method, bias, sd, *_ in table.rows:
        if label in ("1e-14", "1e-12"):  # the smallest and the largest level
            assert f"{method} relative bias {cell_percent(bias)}, sd {sd}" in text
    # the data behind it: LS is biased far beyond IV at the largest level
    ls, iv = inputs["batch"], inputs["iv"]
    assert abs(ls.relative_bias[-1, -1, 0]) > 100 * abs(iv.relative_bias[-1, -1, 0])


class _Page(HTMLParser):
    """Collects headings in order, images, details elements, and checks tags balance."""

    VOID = frozenset({"img", "meta", "br", "hr", "link", "input", "path", "use", "rect", "stop"})

    def __init__(self):
        super().__init__()
        self.stack, self.h2, self.images, self.details, self.errors = [], [], [], [], []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "h2":
            self.h2.append(attrs.get("id"))
        if tag == "img":
            self.images.append(attrs.get("src", ""))
        if tag == "details":
            self.details.append(attrs)
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        if tag == "img":
            self.images.append(dict(attrs).get("src", ""))

    def handle_endtag(self, tag):
        if tag in self.VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes <{self.stack[-1] if self.stack else None}>")
            return
        self.stack.pop()


def _png_size(src: str) -> tuple[int, int]:
    head, _, data = src.partition(",")
    assert head == "data:image/png;base64"
    raw = base64.b64decode(data)
    assert raw[:8] == b"\x89PNG\r\n\x1a\n" and raw[12:16] == b"IHDR"
    return struct.unpack(">II", raw[16:24])


def test_the_page_is_well_formed_findings_first_inputs_collapsed(report):
    page = _Page()
    page.feed(report.html.read_text())
    assert page.errors == [] and page.stack == []
    assert page.h2 == ["findings", "figures", "tables"]  # the inputs are a <details> below
    text = report.html.read_text()
    assert text.index("id='findings'") < text.index("id='figures'") < text.index("id='inputs'")
    inputs = next(d for d in page.details if d.get("id") == "inputs")
    assert "open" not in inputs  # collapsed
    assert len(page.images) == len(report.figures)
    for src in page.images:
        width, height = _png_size(src)
        assert width > 100 and height > 100


def _chromium() -> str | None:
    return next((p for p in map(shutil.which, ("chromium", "chromium-browser",
                                                "google-chrome")) if p), None)  # fmt: skip


@pytest.mark.parametrize("fmt", ["png", "svg"])
def test_the_page_renders_in_headless_chromium(inputs, report, fmt, tmp_path):
    executable = _chromium()
    if executable is None:
        pytest.skip("no Chromium on this machine (.ci/run installs Debian's chromium); the page "
                    "is validated with an HTML parser only")  # fmt: skip
    sync_api = pytest.importorskip("playwright.sync_api")
    if fmt == "png":
        html = report.html
    else:
        html = ffopt.report([inputs["clean"], inputs["batch"]], tmp_path / "svg", fmt="svg").html
    args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run"]  # fmt: skip
    with sync_api.sync_playwright() as p:
        try:  # a browser that cannot start here says nothing about the page
            browser = p.chromium.launch(executable_path=executable, args=args, timeout=60_000)
        except sync_api.Error as exc:
            pytest.skip(f"Chromium at {executable} does not start here ({exc}); the page is "
                        "validated with an HTML parser only")  # fmt: skip
        try:
            page = browser.new_page()
            problems = []
            page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.goto(html.as_uri(), wait_until="load")
            images = page.evaluate("Array.from(document.images).map(i => [i.complete, "
                                   "i.naturalWidth, i.naturalHeight])")  # fmt: skip
            svgs = page.evaluate("Array.from(document.querySelectorAll('figure > svg'))"
                                 ".map(s => s.getBoundingClientRect().width)")  # fmt: skip
            first_h2 = page.evaluate("document.querySelector('h2').id")
            collapsed = page.evaluate("!document.querySelector('details.inputs').open")
            findings = page.inner_text("h2#findings + section")
        finally:
            browser.close()
    assert problems == []
    assert first_h2 == "findings" and collapsed
    if fmt == "png":
        assert images and all(done and w > 0 and h > 0 for done, w, h in images)
    else:
        assert svgs and all(w > 0 for w in svgs)
    assert re.search(r"Final estimate after task \d+", findings)


def test_a_run_without_estimation_reports_its_fixed_parameter(tmp_path):
    run = ffopt.simulate(PAPER, {"tasks": 2, "estimator": {"mode": "none"},
                                 "feedforward.theta_init": [1.5]})  # fmt: skip
    result = ffopt.report(run, tmp_path / "rep")
    text = " ".join(result.findings[0].sentences)
    task_row = result.tables[0].rows[-1]
    assert text.startswith("no estimation, noise variance 0, 2 tasks.")
    assert f"not estimated): acceleration {task_row[1]} against θ0 {task_row[2]}" in text
    pct = percent_text(run.tasks.theta[-1, 0], 2.0)
    assert f"(relative bias {pct})" in text and "Convergence" not in text


def test_findings_quote_biases_in_percent_with_a_headline_and_a_readable_str(inputs, report):
    """What a reader quotes: the relative bias in percent to 3 significant digits (from the
    same values the table holds to 4), one headline sentence first (the comparison of methods
    at the largest level here: LS biased, IV not), and ``str(finding)`` as one line."""
    ls, iv = from_result(inputs["batch"]), from_result(inputs["iv"])
    ls_pct = 100 * (ls.mean[-1, -1, 0] / ls.reference[-1, -1, 0] - 1)
    iv_pct = 100 * (iv.mean[-1, -1, 0] / iv.reference[-1, -1, 0] - 1)
    assert report.headline == (f"At noise variance {ls.labels[-1]} m², the relative bias of "
                               f"acceleration after the last task is {ls.method} {ls_pct:+#.3g} %, "
                               f"{iv.method} {iv_pct:+#.3g} % (Monte Carlo means).")  # fmt: skip
    assert abs(ls_pct) > 100 * abs(iv_pct)  # the point the headline makes
    page = report.html.read_text()
    assert page.index("class='headline'") < page.index("id='findings'")
    finding = report.findings[0]
    assert str(finding) == f"{finding.subject} ({finding.kind}): " + " ".join(finding.sentences)
    text = " ".join(" ".join(f.sentences) for f in report.findings)
    assert "time(s)" not in text and "(s) " not in text and "the final the" not in text
    assert re.search(r"relative bias [+-]\d(\.\d+)?(e[+-]\d+)? %", text)


@pytest.mark.parametrize(("value", "truth", "text"), [
    (1.859, 2.0, "-7.05 %"), (2.000006, 2.0, "+0.000300 %"), (2.0, 2.0, "0 %"),
    (1.86, 2.0, "-7.00 %"),
    (1e-9, 0.0, "+1e-09 (absolute; the reference is 0)"),
])  # fmt: skip
def test_percent_text_has_three_significant_digits(value, truth, text):
    from ffopt.result_tables import cell_percent, counted, percent_text

    assert percent_text(value, truth) == text
    assert (
        cell_percent("-7.053e-02") == "-7.05 %" and cell_percent("+1.0e-09 abs") == "+1.0e-09 abs"
    )
    assert counted(1, "task") == "1 task" and counted(3, "task") == "3 tasks"
