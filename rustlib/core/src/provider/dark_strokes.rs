//! Placeholder: the classical line extractor (filled in by its implementation).
