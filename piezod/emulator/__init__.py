"""A fake driver board: the protocol's board side, a segment queue and a motion model, on any link."""
