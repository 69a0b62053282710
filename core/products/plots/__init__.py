"""Plots of the products: one figure per product, PNG files beside the tables."""
