//! Inference engine (SPEC §5): ONNX Runtime loading, model manifests, per-model session pools
//! behind bounded queues, and the bounded CPU pool for work outside ONNX Runtime.
