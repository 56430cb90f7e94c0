"""Tools that turn data into msotool sessions (read through io/, write session folders)."""
