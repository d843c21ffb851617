"""Thin typer CLIs, one per DVC stage: options, config section, one call into wizard_core, outputs."""
