"""Command-line tools: CLI, bring-up, driver check, report, replay."""
