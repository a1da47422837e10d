"""motion_structure — see DESIGN.md."""
