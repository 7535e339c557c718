"""The serial link's helpers shared by the commands that open one (hil, and any streaming command)."""
