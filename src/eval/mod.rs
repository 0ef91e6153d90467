//! Depth evaluation (SPEC §3): metrics, alignment, and the dataset runner behind Table I.
