"""Using a finished run: its saved state, the recovered reward, the trained policy."""
