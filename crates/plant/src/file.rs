//! User plants from TOML files: the same [`LinearModel`] the builtins give, read with an error
//! that names the file, the key and the reason.
//!
//! ```toml
//! name = "cart"              # optional, defaults to the file stem
//! period = 0.01              # seconds
//! A = [[1.0, 0.01], [0.0, 1.0]]
//! B = [[0.0], [0.01]]
//! C = [[0.0, 1.0]]           # constrained output y = C x + D u
//! D = [[0.0]]
//! H = [[1.0], [-1.0]]        # H y <= h
//! h = [1.0, 1.0]
//! Bw = [[0.001], [0.0]]      # W = Bw [-1, 1]^d (optional: no disturbance)
//! C_out = [[1.0, 0.0]]       # tracked output (optional: the first state)
//! output_names = ["velocity"]  # optional
//! state_names = ["x", "v"]     # optional
//! Q = [1.0, 1.0]             # MPC stage weight diag(Q), one per state (optional: identity)
//! R = [1.0]                  # MPC stage weight diag(R), one per input (optional: identity)
//! ```
//!
//! The model is used as written: for the Reference Governor family it must already include
//! its inner loop (a Schur-stable A).

use std::path::Path;

use nalgebra::{DMatrix, DVector};
use serde::Deserialize;

use crate::{LinearModel, PlantError};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    name: Option<String>,
    period: f64,
    #[serde(rename = "A")]
    a: Vec<Vec<f64>>,
    #[serde(rename = "B")]
    b: Vec<Vec<f64>>,
    #[serde(rename = "C")]
    c: Vec<Vec<f64>>,
    #[serde(rename = "D")]
    d: Vec<Vec<f64>>,
    #[serde(rename = "H")]
    h: Vec<Vec<f64>>,
    #[serde(rename = "h")]
    h_rhs: Vec<f64>,
    #[serde(rename = "Bw")]
    bw: Option<Vec<Vec<f64>>>,
    #[serde(rename = "C_out")]
    c_out: Option<Vec<Vec<f64>>>,
    output_names: Option<Vec<String>>,
    state_names: Option<Vec<String>>,
    #[serde(rename = "Q")]
    q: Option<Vec<f64>>,
    #[serde(rename = "R")]
    r: Option<Vec<f64>>,
}

/// The MPC stage weights a model file carries: diag(Q) and diag(R).
#[derive(Debug, Clone, PartialEq)]
pub struct FileWeights {
    /// diag(Q), one entry per state, each finite and >= 0.
    pub q: Vec<f64>,
    /// diag(R), one entry per input, each finite and > 0.
    pub r: Vec<f64>,
}

fn check_weights(
    model: &LinearModel,
    q: Option<Vec<f64>>,
    r: Option<Vec<f64>>,
) -> Result<Option<FileWeights>, PlantError> {
    let bad = |field: &str, reason: String| PlantError::Invalid {
        model: model.name.clone(),
        field: field.into(),
        reason,
    };
    let check = |field: &str, v: &Option<Vec<f64>>, len: usize, strict: bool| {
        let Some(v) = v else {
            return Ok(vec![1.0; len]);
        };
        if v.len() != len {
            return Err(bad(field, format!("{} entries, expected {len}", v.len())));
        }
        match v
            .iter()
            .position(|x| !(x.is_finite() && (*x > 0.0 || (!strict && *x == 0.0))))
        {
            Some(i) => Err(bad(
                field,
                format!(
                    "entry {i} = {} must be finite and {}",
                    v[i],
                    if strict { "> 0" } else { ">= 0" }
                ),
            )),
            None => Ok(v.clone()),
        }
    };
    if q.is_none() && r.is_none() {
        return Ok(None);
    }
    Ok(Some(FileWeights {
        q: check("Q", &q, model.n(), false)?,
        r: check("R", &r, model.m(), true)?,
    }))
}

fn matrix(model: &str, field: &str, rows: &[Vec<f64>]) -> Result<DMatrix<f64>, PlantError> {
    let cols = rows.first().map_or(0, |r| r.len());
    if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != cols) {
        return Err(PlantError::Invalid {
            model: model.into(),
            field: field.into(),
            reason: format!("row {i} has {} entries, row 0 has {cols}", r.len()),
        });
    }
    Ok(DMatrix::from_fn(rows.len(), cols, |i, j| rows[i][j]))
}

/// Whether a `--plant` value names a model file rather than a builtin.
pub fn is_model_file(name: &str) -> bool {
    name.ends_with(".toml")
}

/// Parses a model from TOML text; `origin` names the file in errors.
pub fn parse(text: &str, origin: &str) -> Result<LinearModel, PlantError> {
    parse_with_weights(text, origin).map(|(m, _)| m)
}

/// Parses a model and the MPC weights it carries (`None` when it has neither `Q` nor `R`;
/// one of them alone is the other's identity).
pub fn parse_with_weights(
    text: &str,
    origin: &str,
) -> Result<(LinearModel, Option<FileWeights>), PlantError> {
    let mut raw: Raw = toml::from_str(text).map_err(|e| PlantError::File {
        path: origin.into(),
        reason: e.to_string(),
    })?;
    let (weights_q, weights_r) = (raw.q.take(), raw.r.take());
    let stem = Path::new(origin)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("plant")
        .to_string();
    let name = raw.name.clone().unwrap_or(stem);
    let a = matrix(&name, "A", &raw.a)?;
    let n = a.nrows();
    let p = raw.c.len();
    let model = LinearModel {
        b: matrix(&name, "B", &raw.b)?,
        c: matrix(&name, "C", &raw.c)?,
        d: matrix(&name, "D", &raw.d)?,
        h: matrix(&name, "H", &raw.h)?,
        h_rhs: DVector::from_vec(raw.h_rhs),
        bw: match &raw.bw {
            Some(bw) => matrix(&name, "Bw", bw)?,
            None => DMatrix::zeros(n, 1),
        },
        c_out: match &raw.c_out {
            Some(c) => matrix(&name, "C_out", c)?,
            None => DMatrix::from_fn(1, n, |_, j| if j == 0 { 1.0 } else { 0.0 }),
        },
        output_names: raw
            .output_names
            .unwrap_or_else(|| (0..p).map(|i| format!("y{i}")).collect()),
        state_names: raw
            .state_names
            .unwrap_or_else(|| (0..n).map(|i| format!("x{i}")).collect()),
        period: raw.period,
        a,
        name,
    };
    model.validate()?;
    let weights = check_weights(&model, weights_q, weights_r)?;
    Ok((model, weights))
}

/// Reads a model file.
pub fn read(path: &Path) -> Result<LinearModel, PlantError> {
    let text = std::fs::read_to_string(path).map_err(|source| PlantError::Read {
        path: path.display().to_string(),
        source,
    })?;
    parse(&text, &path.display().to_string())
}

/// Reads the MPC weights a model file carries.
pub fn read_weights(path: &Path) -> Result<Option<FileWeights>, PlantError> {
    let text = std::fs::read_to_string(path).map_err(|source| PlantError::Read {
        path: path.display().to_string(),
        source,
    })?;
    parse_with_weights(&text, &path.display().to_string()).map(|(_, w)| w)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
period = 0.01
A = [[0.5, 0.0], [0.0, 0.5]]
B = [[0.5], [0.0]]
C = [[1.0, 0.0]]
D = [[0.0]]
H = [[1.0], [-1.0]]
h = [1.0, 1.0]
"#;

    #[test]
    fn a_good_file_reads() {
        let m = parse(GOOD, "dir/cart.toml").unwrap();
        assert_eq!(m.name, "cart");
        assert_eq!(m.n(), 2);
        assert_eq!(m.bw.ncols(), 1);
    }

    #[test]
    fn a_file_may_carry_mpc_weights() {
        assert_eq!(parse_with_weights(GOOD, "a.toml").unwrap().1, None);
        let with = format!("{GOOD}Q = [10.0, 0.0]\nR = [2.0]\n");
        let (_, w) = parse_with_weights(&with, "a.toml").unwrap();
        assert_eq!(
            w,
            Some(FileWeights {
                q: vec![10.0, 0.0],
                r: vec![2.0]
            })
        );
        let q_only = format!("{GOOD}Q = [3.0, 4.0]\n");
        assert_eq!(
            parse_with_weights(&q_only, "a.toml").unwrap().1.unwrap().r,
            vec![1.0]
        );
        for (bad, says) in [
            ("Q = [1.0]\n", "field Q: 1 entries, expected 2"),
            ("R = [0.0]\n", "field R: entry 0 = 0 must be finite and > 0"),
            ("Q = [1.0, -1.0]\n", "field Q: entry 1"),
        ] {
            let e = parse(&format!("{GOOD}{bad}"), "a.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn errors_name_the_key_and_reason() {
        let nan = GOOD.replace("A = [[0.5, 0.0]", "A = [[nan, 0.0]");
        let e = parse(&nan, "x.toml").unwrap_err().to_string();
        assert!(
            e.contains("field A") && e.contains("(0, 0)") && e.contains("NaN"),
            "{e}"
        );
        let ragged = GOOD.replace("[0.0, 0.5]]", "[0.5]]");
        let e = parse(&ragged, "x.toml").unwrap_err().to_string();
        assert!(e.contains("field A") && e.contains("row 1"), "{e}");
        let missing = GOOD.replace("period = 0.01\n", "");
        let e = parse(&missing, "x.toml").unwrap_err().to_string();
        assert!(e.contains("x.toml") && e.contains("period"), "{e}");
        let typo = format!("{GOOD}\nBW = [[1.0]]\n");
        let e = parse(&typo, "x.toml").unwrap_err().to_string();
        assert!(e.contains("BW"), "{e}");
        let wrong = GOOD.replace("h = [1.0, 1.0]", "h = [1.0]");
        assert!(
            parse(&wrong, "x.toml")
                .unwrap_err()
                .to_string()
                .contains("field h")
        );
    }
}
