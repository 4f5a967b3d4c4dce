//! A Python object as the core's [`ShapeFlowProvider`] (SFG Sec. 4.1's
//! rectified-flow shape generator; DESIGN.md section 5's contract):
//!
//! - `dim`: the latent's length (an int attribute);
//! - `encode_cond(image)`: the conditioning of one video frame, `image`
//!   float32[H,W,4] linear RGB with the mask as straight alpha (row 0 at
//!   the top); any Python object, kept and handed back to `velocity`;
//! - `velocity(x, t, cond)`: `dx/dt` for the latent `x` float32[dim] at
//!   time `t` (t = 1 noise, t = 0 shape), float32[dim];
//! - `decode(x)`: `(positions float32[N,3], triangles uint32/int32[T,3])`,
//!   the mesh the latent stands for, in the mesh's object space with the
//!   frame's root motion removed;
//! - `name` (optional str attribute) names it in reports.
//!
//! The GIL is taken for each call; an exception, a wrong shape or a
//! non-finite value becomes `Error::Provider` (`ProviderError`).

use limber_core::mesh::TriMesh;
use limber_core::pipeline::animate_from_video::ShapeFlowProvider;
use pyo3::prelude::*;

use crate::arrays::{self, Dim};
use crate::convert::owned;

pub struct PyShapeFlow {
    object: Py<PyAny>,
    conds: Vec<Py<PyAny>>,
    dim: usize,
    name: String,
}

fn provider_error(name: &str, message: impl std::fmt::Display) -> limber_core::Error {
    limber_core::Error::Provider(format!("shape-flow provider {name:?}: {message}"))
}

impl PyShapeFlow {
    /// Checks the object's interface and encodes every frame's
    /// conditioning (`rgb` per frame `width * height * 3` linear values,
    /// `masks` per frame `width * height`). Takes the GIL.
    pub fn new(
        object: Py<PyAny>,
        rgb: &[Vec<f32>],
        masks: &[Vec<f32>],
        width: usize,
        height: usize,
    ) -> limber_core::Result<Self> {
        Python::attach(|py| {
            let bound = object.bind(py);
            let name = match bound.getattr("name") {
                Ok(n) => n
                    .extract::<String>()
                    .unwrap_or_else(|_| "python-shape-flow".into()),
                Err(_) => "python-shape-flow".into(),
            };
            for method in ["encode_cond", "velocity", "decode"] {
                if !bound.getattr(method).is_ok_and(|m| m.is_callable()) {
                    return Err(limber_core::Error::input(format!(
                        "shape_flow= needs methods encode_cond(image), velocity(x, t, cond) and decode(x); {name:?} has no {method}"
                    )));
                }
            }
            let dim = bound
                .getattr("dim")
                .and_then(|d| d.extract::<usize>())
                .map_err(|_| {
                    limber_core::Error::input(format!(
                        "shape_flow= needs an int attribute dim (the latent's length); {name:?} has none"
                    ))
                })?;
            if dim == 0 {
                return Err(limber_core::Error::input(format!(
                    "shape-flow provider {name:?} has dim 0"
                )));
            }
            let mut conds = Vec::with_capacity(rgb.len());
            for (k, (frame, mask)) in rgb.iter().zip(masks).enumerate() {
                let rgba: Vec<f32> = frame
                    .chunks_exact(3)
                    .zip(mask)
                    .flat_map(|(c, a)| [c[0], c[1], c[2], *a])
                    .collect();
                let image =
                    owned(py, rgba, &[height, width, 4]).map_err(|e| provider_error(&name, e))?;
                let cond = bound.call_method1("encode_cond", (image,)).map_err(|e| {
                    provider_error(&name, format!("encode_cond of frame {k} raised {e}"))
                })?;
                conds.push(cond.unbind());
            }
            Ok(Self {
                object,
                conds,
                dim,
                name,
            })
        })
    }
}

impl ShapeFlowProvider for PyShapeFlow {
    fn name(&self) -> &str {
        &self.name
    }

    fn frames(&self) -> usize {
        self.conds.len()
    }

    fn dim(&self) -> usize {
        self.dim
    }

    fn velocity(&self, x: &[f32], tau: f32, frame: usize) -> limber_core::Result<Vec<f32>> {
        let cond = self
            .conds
            .get(frame)
            .ok_or_else(|| provider_error(&self.name, format!("no frame {frame}")))?;
        Python::attach(|py| {
            let latent =
                owned(py, x.to_vec(), &[x.len()]).map_err(|e| provider_error(&self.name, e))?;
            let result = self
                .object
                .bind(py)
                .call_method1("velocity", (latent, tau, cond.bind(py)))
                .map_err(|e| provider_error(&self.name, format!("velocity raised {e}")))?;
            let (values, _) = arrays::f32s(&result, "the velocity", &[Dim::Is(self.dim)])
                .map_err(|e| provider_error(&self.name, e))?;
            Ok(values)
        })
    }

    fn decode(&self, x: &[f32]) -> limber_core::Result<TriMesh> {
        Python::attach(|py| {
            let latent =
                owned(py, x.to_vec(), &[x.len()]).map_err(|e| provider_error(&self.name, e))?;
            let result = self
                .object
                .bind(py)
                .call_method1("decode", (latent,))
                .map_err(|e| provider_error(&self.name, format!("decode raised {e}")))?;
            let (positions, triangles) = result
                .extract::<(Bound<'_, PyAny>, Bound<'_, PyAny>)>()
                .map_err(|_| {
                provider_error(&self.name, "decode must return (positions, triangles)")
            })?;
            let (p, t) = arrays::mesh(py, &positions, &triangles)
                .map_err(|e| provider_error(&self.name, format!("decode's mesh: {e}")))?;
            TriMesh::new(p, t)
        })
    }
}
