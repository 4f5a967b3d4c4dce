//! File formats: glTF read/write (the only place Y-up meets Z-up), image
//! sequences and JSON reports.

pub mod scene;
