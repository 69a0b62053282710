"""FEA canopy meshes: reading LS-DYNA decks, VTU/PVD series and any format meshio reads."""
