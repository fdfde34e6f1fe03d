"""Assemble a report: figures (png, svg or pdf) and a self-contained ``report.html``."""

from __future__ import annotations

import base64
import html
import io
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from matplotlib.figure import Figure

from ffopt import store
from ffopt.config import format_yaml
from ffopt.errors import InputError
from ffopt.reporting import figures
from ffopt.reporting.data import RunData, SweepData, from_result, name_results
from ffopt.reporting.findings import Finding, findings, headline
from ffopt.reporting.summaries import (
    comparison_groups,
    config_summary,
    method_comparison,
    run_table,
)
from ffopt.result_tables import TableData, sweep_summary

FORMATS = ("png", "svg", "pdf")


@dataclass(frozen=True)
class ReportResult:
    """What a report produced: figure objects by name, files written, tables."""

    figures: dict[str, Figure]
    files: list[Path]
    html: Path
    tables: list[TableData] = field(default_factory=list)
    findings: list[Finding] = field(default_factory=list)
    #: one sentence of what the data say (the page's first line)
    headline: str = ""


def _safe(key: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in key)


def build_figures(runs: list[RunData], sweeps: list[SweepData]) -> dict[str, Figure]:
    """Every figure of the report, by name; one that cannot be drawn (:func:`_drawn`) is left
    out with a warning."""
    out: dict[str, Figure] = {}

    def add(name: str, draw, *args, **kwargs) -> None:
        fig = _drawn(name, draw, *args, **kwargs)
        if fig is not None:
            out[name] = fig

    if runs:
        add("parameter", figures.parameter_figure, runs)
        add("error", figures.error_figure, runs)
        add("control", figures.control_figure, runs)
    by_parameter: dict[str, list[SweepData]] = {}
    for sw in sweeps:  # one set of figures per swept key, noise first
        by_parameter.setdefault(sw.parameter, []).append(sw)
    for parameter, group in sorted(by_parameter.items(), key=lambda kv: kv[0] != "noise.variance"):
        prefix = "sweep" if parameter == "noise.variance" else f"sweep_{_safe(parameter)}"
        add(f"{prefix}_mean", figures.sweep_mean_figure, group)
        add(f"{prefix}_bias", figures.sweep_bias_figure, group)
        add(f"{prefix}_spread", figures.sweep_spread_figure, group)
        if parameter != "noise.variance":
            add(f"{prefix}_std", figures.sweep_std_figure, group)
        add(f"{prefix}_rms", figures.sweep_rms_figure, group)
    if sweeps:
        for i, group in enumerate(comparison_groups(sweeps)):
            add(f"methods_{i + 1}", figures.method_comparison_figure, group)
            for p, name in enumerate(group[0].basis_names[1:], start=1):  # each parameter
                add(f"methods_{i + 1}_{_safe(name)}", figures.method_comparison_figure, group, p=p)
    return out


#: What matplotlib raises for values it cannot place (an overflowing axis, error bars that
#: come out negative where a damaged file's interval does not hold its mean).
UNDRAWABLE = (OverflowError, ValueError)


def _drawn(name: str, draw, *args, **kwargs) -> Figure | None:
    """``draw(*args, **kwargs)``, or None with a warning where the values cannot be drawn."""
    try:
        return draw(*args, **kwargs)
    except UNDRAWABLE as exc:
        _not_drawn(name, exc)
        return None


def _not_drawn(name: str, exc: BaseException) -> None:
    warnings.warn(f"figure {name} not drawn: {exc.__class__.__name__} (values too large to "
                  "plot, or not consistent with each other)", stacklevel=3)  # fmt: skip


def _figure_bytes(fig: Figure, fmt: str) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt, dpi=150)
    return buffer.getvalue()


def _table_html(table: TableData) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in table.columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in row) + "</tr>" for row in table.rows
    )
    return (f"<h3>{html.escape(table.title)}</h3><table><thead><tr>{head}</tr></thead>"
            f"<tbody>{body}</tbody></table>")  # fmt: skip


def _findings_html(items: list[Finding]) -> str:
    parts = []
    for f in items:
        sentences = "".join(f"<li>{html.escape(t)}</li>" for t in f.sentences)
        parts.append(f"<section class='finding'><h3>{html.escape(f.subject)} ({f.kind})</h3>"
                     f"<ul>{sentences}</ul></section>")  # fmt: skip
    return "".join(parts)


def _inputs_html(data: list[RunData | SweepData]) -> str:
    parts = []
    for d in data:
        rows = "".join(
            f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>"
            for k, v in config_summary(d)
        )
        config = html.escape(format_yaml(d.config))
        parts.append(
            f"<h3>{html.escape(d.name)} ({'run' if isinstance(d, RunData) else 'sweep'})</h3>"
            f"<table class='kv'>{rows}</table><details><summary>resolved config</summary>"
            f"<pre>{config}</pre></details>"
        )
    return "".join(parts)


CSS = """body{font-family:sans-serif;max-width:980px;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;
padding:3px 8px;text-align:right;font-size:90%}table.kv td,table.kv th{text-align:left}
img,svg{max-width:100%;height:auto}figure{margin:1em 0}figcaption{font-size:90%;color:#555}
section.finding ul{margin:0.2em 0 1em}
p.headline{font-size:1.15em;font-weight:bold}details.inputs>summary{font-size:1.5em;font-weight:bold;
margin:0.8em 0;cursor:pointer}"""

CAPTIONS = {
    "parameter": "Parameter estimate against time; θ0 dashed; shaded: 99.7 % band from the RLS "
    "covariance (noisy online runs); inset: the convergence (cf. the paper's Fig. 4).",
    "error": "Positioning error r_s − y0 with a scaled reference (cf. the paper's Fig. 5).",
    "control": "Control signals: total u, feedforward u_ff, feedback u_fb.",
    "sweep_mean": "Monte Carlo mean of the estimate with the 99.7 % interval of the mean, and "
    "the bias theory, against the noise variance.",
    "sweep_bias": "Relative bias θ/θ0 − 1 against the noise variance.",
    "sweep_spread": "Every estimate per noise level, and their central 99.7 %.",
    "sweep_rms": "Mean RMS positioning error of the last task against the noise variance.",
    "methods": "The same experiment estimated by different methods (e.g. least squares and "
    "instrumental variables): |relative bias|, standard deviation of the estimate (theory "
    "dashed) and RMS positioning error of the last task, against the noise variance.",
}


def _caption(name: str, sweeps: list[SweepData]) -> str:
    """The caption of figure ``name``; sweeps over a config key say which key."""
    if name.startswith("methods"):
        return CAPTIONS["methods"]
    if name in CAPTIONS:
        return CAPTIONS[name]
    kind = name.rsplit("_", 1)[-1]
    key = next((sw.parameter for sw in sweeps if name == f"sweep_{_safe(sw.parameter)}_{kind}"),
               "the swept key")  # fmt: skip
    texts = {
        "mean": "Monte Carlo mean of the estimate with the 99.7 % interval of the mean, the "
        "theory where it applies, and the bias reference",
        "bias": "Relative bias of the estimate",
        "spread": "Every estimate per value, and their central 99.7 %",
        "std": "Monte Carlo standard deviation of the estimate (theory where it applies)",
        "rms": "Mean RMS positioning error of the last task",
    }
    return f"{texts.get(kind, kind)}, against {key} (the same noise streams at every value)."


def build_report(results: list, out_dir: Path, fmt: str = "png", force: bool = False,
                 read=None, labels: list[str | None] | None = None) -> ReportResult:  # fmt: skip
    """Draw the figures of ``results`` (:class:`ffopt.Run` / :class:`ffopt.Sweep` objects or
    result file paths, which ``read`` turns into those: :func:`ffopt.read`), write them and
    ``report.html``: findings, figures, tables, inputs."""
    if fmt not in FORMATS:
        raise InputError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    if not results:
        raise InputError("no result files given")
    data = [from_result(read(Path(r)) if isinstance(r, str | os.PathLike) else r)
            for r in results]  # fmt: skip
    name_results(data, labels)
    runs = [d for d in data if isinstance(d, RunData)]
    sweeps = [d for d in data if isinstance(d, SweepData)]
    out_dir = Path(out_dir)
    page = out_dir / "report.html"
    store.check_writable(page, force)
    figs = build_figures(runs, sweeps)
    for name in figs:  # every target checked before anything is written
        store.check_writable(out_dir / f"{name}.{fmt}", force)
    rendered: dict[str, tuple[bytes, bytes]] = {}  # drawn before anything is written
    for name, fig in figs.items():
        try:
            content = _figure_bytes(fig, fmt)
            png = content if fmt in ("png", "svg") else _figure_bytes(fig, "png")
        except UNDRAWABLE as exc:  # values beyond what a plot can place
            _not_drawn(name, exc)
            continue
        rendered[name] = (content, png)
    tables = [run_table(r) for r in runs] + [sweep_summary(s) for s in sweeps]
    tables += [method_comparison(group) for group in comparison_groups(sweeps)]
    contents: dict[str, bytes] = {}  # file name -> bytes: everything made before any is written
    sections = []
    for name, (content, png) in rendered.items():
        file_name = f"{name}.{fmt}"
        contents[file_name] = content
        if fmt == "svg":
            body = content.decode()
            body = body[body.index("<svg") :]
        else:
            body = (
                f"<img alt='{name}' src='data:image/png;base64,{base64.b64encode(png).decode()}'>"
            )
            if fmt == "pdf":
                body += f"<p><a href='{file_name}'>{file_name}</a></p>"
        caption = _caption(name, sweeps)
        sections.append(f"<figure>{body}<figcaption>{html.escape(caption)}"
                        f"</figcaption></figure>")  # fmt: skip
    found = findings(runs, sweeps)
    summary = headline(runs, sweeps)
    document = (
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>ffopt report</title>"
        f"<style>{CSS}</style></head><body><h1>ffopt report</h1>"
        f"<p class='headline'>{html.escape(summary)}</p>"
        f"<h2 id='findings'>Findings</h2>{_findings_html(found)}"
        f"<h2 id='figures'>Figures</h2>{''.join(sections)}"
        f"<h2 id='tables'>Tables</h2>{''.join(_table_html(t) for t in tables)}"
        f"<details class='inputs' id='inputs'><summary>Inputs</summary>{_inputs_html(data)}"
        "</details></body></html>"
    )
    contents[page.name] = document.encode("utf-8", "replace")  # file names undecodable as text
    files = store.write_files_together(out_dir, contents, force)
    return ReportResult(figs, files, page, tables, found, summary)
