"""The network pilot's lockstep loop: today's path against the one before issue 14's part 4."""
