"""Independent numpy check of the modal-error-ratio floors that `tetrad evaluate` prints.

From OOPAO's own slopes (noisy and noiseless, 200 frames per magnitude) and interaction matrix:
R = pinv(IM[:, :n]) (n = 125 at mag 14, 20 at mag 16), m = R s; per mode k, S_k = sum m0_k^2 and
N_k = sum (mn_k - m0_k)^2 over the frames.
  no modal signal:       sum S / sum N
  oracle per-mode Wiener: sum S N / (S + N) / sum N
Run once:  python3 data/oopao-vlt/floors.py ../shared/reference/oopao-vlt
The printed values are asserted by tests/tests/oopao_quality.rs (numpy is not needed by tests).
"""
import sys
import numpy as np

src = sys.argv[1] if len(sys.argv) > 1 else "../shared/reference/oopao-vlt"
im = np.load(f"{src}/interaction_matrix_KL344.npy").astype(np.float64)
for mag, n in ((14, 125), (16, 20)):
    r = np.linalg.pinv(im[:, :n])
    m0 = np.load(f"{src}/slopes_mag{mag}_noiseless.npy").astype(np.float64) @ r.T
    mn = np.load(f"{src}/slopes_mag{mag}_noisy.npy").astype(np.float64) @ r.T
    s = (m0 ** 2).sum(0)
    e = ((mn - m0) ** 2).sum(0)
    print(f"mag {mag}: no modal signal {s.sum() / e.sum():.4f}, "
          f"oracle per-mode Wiener {(s * e / (s + e)).sum() / e.sum():.4f}")
