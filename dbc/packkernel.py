"""The compiled inner loop of :class:`.vector.GroupPacker` (numba; loaded only by the node that sends truth).

A plant cycle cuts its 36 truth frames from 4 truth rows; in numpy that was a
dozen array operations of ~1 us of call overhead each for a few hundred
values, per group and cycle.  The same arithmetic as :meth:`.vector.Layout.pack`,
element by element in one compiled call (few arguments: numba's dispatch
costs per argument).
"""
import numpy as np
from numba import njit

#: rows of the signal table :func:`pack_words` takes (one column per signal)
TAKE, MODULUS, OFFSET, SCALE, LOW, HIGH, LENGTH, START, OWNER = range(9)


@njit(cache=True)
def pack_words(matrix, table, n_messages):
    """(n_messages, n) little-endian payload words from ``matrix`` (n, sources) of physical values.

    Signal j (column j of ``table``) reads column TAKE of ``matrix``; when its
    MODULUS is > 0 it is a wrap-around counter (int64 truncation, then modulo),
    otherwise it is rounded to its resolution (``(v - OFFSET) / SCALE``, half to
    even) and saturated to its raw range [LOW, HIGH]; its LENGTH bits go to bit
    START of the word of message OWNER.
    """
    n = matrix.shape[0]
    words = np.zeros((n_messages, n), dtype=np.uint64)
    for j in range(table.shape[1]):
        column, modulus = int(table[TAKE, j]), table[MODULUS, j]
        offset, scale, low, high = table[OFFSET, j], table[SCALE, j], table[LOW, j], table[HIGH, j]
        mask = (np.int64(1) << np.int64(table[LENGTH, j])) - 1
        start, owner = np.uint64(table[START, j]), int(table[OWNER, j])
        for i in range(n):
            v = matrix[i, column]
            if modulus > 0.0:
                v = np.trunc(v)
                v = v - np.floor(v / modulus) * modulus
            v = np.rint((v - offset) / scale)
            if v < low:
                v = low
            elif v > high:
                v = high
            words[owner, i] |= np.uint64(np.int64(v) & mask) << start
    return words
