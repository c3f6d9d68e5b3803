"""UI: View3D > Sidebar > "RBM" panels, menu entries, the preferences."""
