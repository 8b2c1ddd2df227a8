"""Example policies for `farm eval --policy pkg.module:factory` (docs/evaluate.md#your-own-policy)."""
