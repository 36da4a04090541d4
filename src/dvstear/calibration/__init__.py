"""Camera intrinsics, hand-eye and API error correction, and the rig folder that keeps them."""
