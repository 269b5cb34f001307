//! Fixed-step integrators on nalgebra fixed-size vectors.
