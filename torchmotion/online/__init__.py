"""torchmotion.online (see DESIGN.md section 2)."""
