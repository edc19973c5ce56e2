"""Copy the few OOPAO reference files the tests need into the repo, in compact form.

Run once from the repository root:  python3 data/oopao-vlt/make_fixtures.py ../shared/reference/oopao-vlt
Needs numpy only. The outputs are committed; neither the build nor the tests run Python.
"""
import sys, os
import numpy as np

src = sys.argv[1] if len(sys.argv) > 1 else "../shared/reference/oopao-vlt"
dst = os.path.dirname(os.path.abspath(__file__))

def save(name, arr):
    np.save(os.path.join(dst, name), arr)
    print(name, arr.dtype, arr.shape)

for mag in (14, 16):
    noisy = np.load(f"{src}/frames_mag{mag}_noisy.npy")
    as_i8 = noisy.astype(np.int8)
    assert np.array_equal(as_i8.astype(np.float32), noisy), "noisy frames are not small integers"
    save(f"frames_mag{mag}_noisy_i8.npy", as_i8)
    save(f"slopes_mag{mag}_noiseless.npy", np.load(f"{src}/slopes_mag{mag}_noiseless.npy").astype(np.float32))
    save(f"slopes_mag{mag}_noisy_first20.npy", np.load(f"{src}/slopes_mag{mag}_noisy.npy")[:20].astype(np.float32))
    mask = np.load(f"{src}/valid_pixel_mask_48x48.npy")
    clean = np.load(f"{src}/frames_mag{mag}_noiseless.npy")
    save(f"valid_flux_noiseless_mag{mag}.npy", clean[:, mask].sum(axis=1).astype(np.float64))
save("sample_mag14_noisy.npy", np.load(f"{src}/frames_mag14_noisy.npy")[:20].astype(np.float32))
save("ref_frame_flat_mag10.npy", np.load(f"{src}/ref_frame_flat_mag10.npy").astype(np.float32))
save("dm_valid_actuators_21x21.npy", np.load(f"{src}/dm_valid_actuators_21x21.npy").astype(np.uint8))
save("M2C_KL.npy", np.load(f"{src}/M2C_KL.npy").astype(np.float32))
save("valid_pixel_mask_48x48.npy", np.load(f"{src}/valid_pixel_mask_48x48.npy").astype(np.uint8))
save("reference_slopes_2D.npy", np.load(f"{src}/reference_slopes_2D.npy").astype(np.float32))
save("interaction_matrix_KL125.npy", np.ascontiguousarray(np.load(f"{src}/interaction_matrix_KL344.npy")[:, :125]).astype(np.float32))
