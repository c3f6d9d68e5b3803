"""Operators: one module per user action; thin (read UI state, call the core, write Blender data)."""
