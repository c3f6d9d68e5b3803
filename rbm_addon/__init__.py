"""RBM Mocap core: rigid-body-marker tracks to SMPL motion. Imports numpy only, never bpy."""
