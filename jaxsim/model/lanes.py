"""The width of a block: trials come in whole lanes (plain arithmetic, importable without JAX:
the command line sizes a sweep's workers before it imports JAX)."""

# Blocks are padded to a multiple of LANES trials. XLA vectorises the trial axis, and its
# scalar remainder loops contract multiply-adds differently from the vector body, so a trial
# computed in a remainder lane differs in the last bit; with every block a multiple of 16 every
# trial takes the vector path and the results do not depend on the block size (tested).
LANES = 16


def padded(n: int) -> int:
    """The block size actually compiled for n trials: a multiple of LANES."""
    return max(LANES, -(-int(n) // LANES) * LANES)
