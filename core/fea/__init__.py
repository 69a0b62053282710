"""The FEA overlay: the mesh aligned with the reconstruction and the signed distances between them."""
