"""Figures and a readable report from run and sweep files (matplotlib, no display needed)."""

from ffopt.reporting.build import ReportResult, build_report

__all__ = ["ReportResult", "build_report"]
