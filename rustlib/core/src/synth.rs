//! Procedural characters with known skeletons, weights and motion, for tests, benchmarks and the demo.
