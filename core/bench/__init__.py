"""Benchmarks and reference pipelines that ChuteScope's own reconstruction is measured against."""
