"""torchmotion.functional (see DESIGN.md section 2)."""
