"""Token vocabulary of the SATO format (SPEC §2.2). The one place token ids live.

Per axis a quantized coordinate ``q ∈ [0, 512)`` splits as ``q = a*128 + b*16 + c``;
the level codes are z-major so sorting codes sorts vertices by (z, y, x).
"""

GRID = 512  # quantization cells per axis
C1_BASE_CELLS = 4  # a ∈ [0, 4)
C2_BASE_CELLS = 8  # b ∈ [0, 8)
C3_BASE_CELLS = 16  # c ∈ [0, 16)

NUM_C1 = C1_BASE_CELLS**3  # 64
NUM_C2 = C2_BASE_CELLS**3  # 512
NUM_C3 = C3_BASE_CELLS**3  # 4096

C1GEO_OFFSET = 0  # coarse cell, vertex continuing the current strip
C1T_OFFSET = C1GEO_OFFSET + NUM_C1  # 64: first vertex of a new strip
C1UV_OFFSET = C1T_OFFSET + NUM_C1  # 128: first vertex of a new UV island
C2_OFFSET = C1UV_OFFSET + NUM_C1  # 192
C3_OFFSET = C2_OFFSET + NUM_C2  # 704
NUM_LEVEL_TOKENS = C3_OFFSET + NUM_C3  # 4800

BOS = NUM_LEVEL_TOKENS  # 4800
EOS = BOS + 1  # 4801
PAD = BOS + 2  # 4802
VOCAB_SIZE = PAD + 1  # 4803 real ids

# Embedding / logit tables are padded to a multiple of this; padded ids are never sampled.
VOCAB_PAD_MULTIPLE = 128
PADDED_VOCAB_SIZE = -(-VOCAB_SIZE // VOCAB_PAD_MULTIPLE) * VOCAB_PAD_MULTIPLE  # 4864
