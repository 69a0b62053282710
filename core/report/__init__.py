"""The take report: TAKE/analysis/report.html from every result on disk."""
