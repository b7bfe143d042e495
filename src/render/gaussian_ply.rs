//! 3D Gaussian scenes and their PLY form.
//!
//! [`Gaussians`] holds activated parameters (linear scales, opacity in [0, 1], quaternion w-first, SH coefficients
//! coefficient-major `[n][coef][colour]`). The PLY layout is the one the original 3DGS trainers and gsplat write:
//! `x y z nx ny nz f_dc_0..2 f_rest_0..(3K−4) opacity scale_0..2 rot_0..3`, all `float`, opacity stored as a logit
//! and scales as logs. The two known orderings of `f_rest` are [`ShLayout::ChannelMajor`] (3DGS: all red
//! coefficients, then green, then blue) and [`ShLayout::CoefficientMajor`] (TGS's `save_ply`, spec §9.4:
//! `f_rest_{3m+c}` = coefficient m+1, colour c). The header cannot tell them apart, so the caller chooses; we write
//! the 3DGS layout by default so our files open in common viewers.
//!
//! Defined results: the SH degree is inferred from the number of `f_rest_*` properties (0, 9, 24 or 45 → degree 0–3);
//! missing `f_dc_*` means grey (SH 0) and missing `f_rest_*` means degree 0; `x y z`, `opacity`, `scale_*` and `rot_*`
//! are required. Any NaN or infinite value read is an error naming the property and the row. On write, opacity is
//! clamped to [1e−6, 1 − 1e−6] before the logit and scales to ≥ 1e−30 before the log, so the file stays finite.

use crate::io::ply::{Ply, PlyElement, PlyFormat, PlyProperty};
use crate::{Error, Result};
use std::path::Path;

/// The `f_rest_*` ordering of a Gaussian PLY (see the module doc).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShLayout {
    /// Standard 3DGS / gsplat: f_rest_{c·(K−1) + m}.
    ChannelMajor,
    /// TGS `save_ply`: f_rest_{3m + c}.
    CoefficientMajor,
}

/// A Gaussian scene with activated parameters.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Gaussians {
    pub means: Vec<[f32; 3]>,
    /// Standard deviations along the local axes (exp of the PLY values).
    pub scales: Vec<[f32; 3]>,
    /// (w, x, y, z); renderers normalise it (q / max(‖q‖, 1e−12), so the zero quaternion is the identity rotation).
    pub rotations: Vec<[f32; 4]>,
    /// In [0, 1] (sigmoid of the PLY value).
    pub opacities: Vec<f32>,
    /// `[n][(degree+1)²][3]` flattened, coefficient-major.
    pub sh: Vec<f32>,
    pub sh_degree: u32,
}

/// The SH degree d ≤ 3 whose (d + 1)² coefficients per colour are `coeffs`; an error naming the Gaussian decoder
/// otherwise.
pub fn sh_degree_of(coeffs: usize) -> crate::Result<u32> {
    match coeffs {
        1 => Ok(0),
        4 => Ok(1),
        9 => Ok(2),
        16 => Ok(3),
        k => Err(crate::Error::shape(
            "gaussian decoder",
            format!("{k} SH coefficients per colour is not (d+1)² for d ≤ 3"),
        )),
    }
}

impl Gaussians {
    pub fn len(&self) -> usize {
        self.means.len()
    }
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }
    /// Number of SH coefficients per colour, (degree + 1)².
    pub fn sh_coeffs(&self) -> usize {
        ((self.sh_degree + 1) * (self.sh_degree + 1)) as usize
    }

    /// Round splats: Gaussian i at `means[i]` with standard deviation `sigmas[i]` on every axis, view-independent
    /// colour `rgb[i]` (linear, what the renderer outputs: the degree-0 SH term is (rgb − 0.5) / SH_C0) and
    /// `opacity`. Lengths must agree.
    pub fn isotropic(
        means: Vec<[f32; 3]>,
        sigmas: &[f32],
        rgb: &[[f32; 3]],
        opacity: f32,
    ) -> Result<Gaussians> {
        let n = means.len();
        if sigmas.len() != n || rgb.len() != n {
            return Err(Error::input(format!(
                "splats: {n} means, {} sizes, {} colours",
                sigmas.len(),
                rgb.len()
            )));
        }
        let g = Gaussians {
            means,
            scales: sigmas.iter().map(|&s| [s; 3]).collect(),
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
            opacities: vec![opacity; n],
            sh: rgb
                .iter()
                .flat_map(|c| c.map(|v| (v - 0.5) / super::cpu::SH_C0))
                .collect(),
            sh_degree: 0,
        };
        g.validate()?;
        Ok(g)
    }

    /// Checks lengths, the degree (≤ 3) and that every value is finite; the error names the field and the row.
    pub fn validate(&self) -> Result<()> {
        let n = self.len();
        if self.sh_degree > 3 {
            return Err(Error::input(format!(
                "SH degree {} is above 3",
                self.sh_degree
            )));
        }
        let k = self.sh_coeffs();
        if self.scales.len() != n
            || self.rotations.len() != n
            || self.opacities.len() != n
            || self.sh.len() != n * k * 3
        {
            return Err(Error::input(format!(
                "Gaussian arrays disagree: {n} means, {} scales, {} rotations, {} opacities, {} SH values \
                 (expected {})",
                self.scales.len(),
                self.rotations.len(),
                self.opacities.len(),
                self.sh.len(),
                n * k * 3
            )));
        }
        let bad = |what: &str, i: usize| {
            Err(Error::input(format!(
                "Gaussian {i}: {what} is NaN or infinite"
            )))
        };
        for i in 0..n {
            if !self.means[i].iter().all(|v| v.is_finite()) {
                return bad("position", i);
            }
            if !self.scales[i].iter().all(|v| v.is_finite()) {
                return bad("scale", i);
            }
            if !self.rotations[i].iter().all(|v| v.is_finite()) {
                return bad("rotation", i);
            }
            if !self.opacities[i].is_finite() {
                return bad("opacity", i);
            }
            if !self.sh[i * k * 3..(i + 1) * k * 3]
                .iter()
                .all(|v| v.is_finite())
            {
                return bad("SH coefficient", i);
            }
        }
        Ok(())
    }

    /// Reads the `vertex` element of a Gaussian PLY.
    pub fn from_ply(ply: &Ply, layout: ShLayout) -> Result<Gaussians> {
        let v = ply.require("vertex")?;
        let n = v.count;
        let col = |name: &str| -> Result<Vec<f32>> {
            let c = v.scalar_f32(name)?;
            if let Some(i) = c.iter().position(|x| !x.is_finite()) {
                return Err(Error::input(format!(
                    "PLY property `vertex.{name}` row {i} is {}",
                    c[i]
                )));
            }
            Ok(c)
        };
        let [x, y, z] = [col("x")?, col("y")?, col("z")?];
        let op = col("opacity")?;
        let s = [col("scale_0")?, col("scale_1")?, col("scale_2")?];
        let r = [col("rot_0")?, col("rot_1")?, col("rot_2")?, col("rot_3")?];
        let n_rest = (0..).take_while(|i| v.has(&format!("f_rest_{i}"))).count();
        let sh_degree = match n_rest {
            0 => 0,
            9 => 1,
            24 => 2,
            45 => 3,
            m => {
                return Err(Error::input(format!(
                    "PLY has {m} consecutive f_rest_* properties; expected 0, 9, 24 or 45 (SH degree 0–3)"
                )))
            }
        };
        let k = ((sh_degree + 1) * (sh_degree + 1)) as usize;
        let dc = if v.has("f_dc_0") {
            [col("f_dc_0")?, col("f_dc_1")?, col("f_dc_2")?]
        } else {
            [vec![0.0; n], vec![0.0; n], vec![0.0; n]]
        };
        let rest: Vec<Vec<f32>> = (0..n_rest)
            .map(|i| col(&format!("f_rest_{i}")))
            .collect::<Result<_>>()?;
        let mut sh = vec![0f32; n * k * 3];
        for i in 0..n {
            for c in 0..3 {
                sh[i * k * 3 + c] = dc[c][i];
                for m in 0..k - 1 {
                    let idx = match layout {
                        ShLayout::ChannelMajor => c * (k - 1) + m,
                        ShLayout::CoefficientMajor => 3 * m + c,
                    };
                    sh[i * k * 3 + (m + 1) * 3 + c] = rest[idx][i];
                }
            }
        }
        let sigmoid = |x: f32| 1.0 / (1.0 + (-x).exp());
        let g = Gaussians {
            means: (0..n).map(|i| [x[i], y[i], z[i]]).collect(),
            scales: (0..n)
                .map(|i| [s[0][i].exp(), s[1][i].exp(), s[2][i].exp()])
                .collect(),
            rotations: (0..n)
                .map(|i| [r[0][i], r[1][i], r[2][i], r[3][i]])
                .collect(),
            opacities: op.iter().map(|&o| sigmoid(o)).collect(),
            sh,
            sh_degree,
        };
        // exp of a large finite log-scale can overflow; report it rather than render infinities.
        g.validate()?;
        Ok(g)
    }

    /// Reads a Gaussian PLY file; errors name the file.
    pub fn read_ply(path: impl AsRef<Path>, layout: ShLayout) -> Result<Gaussians> {
        let path = path.as_ref();
        let ply = Ply::read(path)?;
        // from_ply holds a copy of every column as f32 beside the Gaussians it builds (also f32): about twice the
        // f32 size of the vertex table.
        if let Some(v) = ply.element("vertex") {
            let need = v.count.saturating_mul(v.properties.len()).saturating_mul(8);
            crate::io::input::check_budget(need, path, "Gaussian scene")?;
        }
        Gaussians::from_ply(&ply, layout).map_err(|e| match e {
            Error::Input(msg) => Error::file(path, msg),
            e => e,
        })
    }

    /// The PLY form (binary little endian, all `float`), in the given `f_rest` layout.
    pub fn to_ply(&self, layout: ShLayout) -> Result<Ply> {
        self.validate()?;
        let n = self.len();
        let k = self.sh_coeffs();
        let mut v = PlyElement::new("vertex", n);
        let comp = |f: &dyn Fn(usize) -> f32| -> Vec<f32> { (0..n).map(f).collect() };
        for (a, name) in ["x", "y", "z"].iter().enumerate() {
            v.push(PlyProperty::scalar_f32(name, &comp(&|i| self.means[i][a])))?;
        }
        for name in ["nx", "ny", "nz"] {
            v.push(PlyProperty::scalar_f32(name, &vec![0.0; n]))?;
        }
        for c in 0..3 {
            v.push(PlyProperty::scalar_f32(
                &format!("f_dc_{c}"),
                &comp(&|i| self.sh[i * k * 3 + c]),
            ))?;
        }
        for j in 0..3 * (k - 1) {
            let (m, c) = match layout {
                ShLayout::ChannelMajor => (j % (k - 1), j / (k - 1)),
                ShLayout::CoefficientMajor => (j / 3, j % 3),
            };
            v.push(PlyProperty::scalar_f32(
                &format!("f_rest_{j}"),
                &comp(&|i| self.sh[i * k * 3 + (m + 1) * 3 + c]),
            ))?;
        }
        let logit = |o: f32| {
            let o = (o as f64).clamp(1e-6, 1.0 - 1e-6);
            (o / (1.0 - o)).ln() as f32
        };
        v.push(PlyProperty::scalar_f32(
            "opacity",
            &comp(&|i| logit(self.opacities[i])),
        ))?;
        for a in 0..3 {
            v.push(PlyProperty::scalar_f32(
                &format!("scale_{a}"),
                &comp(&|i| self.scales[i][a].max(1e-30).ln()),
            ))?;
        }
        for a in 0..4 {
            v.push(PlyProperty::scalar_f32(
                &format!("rot_{a}"),
                &comp(&|i| self.rotations[i][a]),
            ))?;
        }
        Ok(Ply {
            format: PlyFormat::BinaryLittleEndian,
            comments: vec!["written by tg-gpu".into()],
            elements: vec![v],
        })
    }

    /// Writes a Gaussian PLY atomically.
    pub fn write_ply(&self, path: impl AsRef<Path>, layout: ShLayout) -> Result<()> {
        self.to_ply(layout)?.write(path)
    }
}
