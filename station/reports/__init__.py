"""Calibration certificates per unit: ``certificate_data`` → ``render_html`` / ``render_pdf``."""

from station.reports.certificate import (
    CalibrationNotFound,
    ReportError,
    certificate_data,
    sha256_file,
)
from station.reports.render import render_html, render_pdf, residual_plots

__all__ = [
    "CalibrationNotFound",
    "ReportError",
    "certificate_data",
    "render_html",
    "render_pdf",
    "residual_plots",
    "sha256_file",
]
