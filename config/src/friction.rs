//! `[friction]`.

use serde::{Deserialize, Serialize};

use crate::*;

/// One direction of a friction file: the coefficients of Eq 16 and, for the `memory` model,
/// the frictional-memory time constant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionFileSet {
    /// N·s/m
    pub f_v: f64,
    /// N
    pub f_c: f64,
    /// N
    pub f_s: f64,
    /// m/s
    pub c_s: f64,
    pub delta: f64,
    /// s
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau_s: Option<f64>,
}

impl FrictionFileSet {
    pub fn set(&self) -> StribeckSet {
        StribeckSet {
            f_v: self.f_v,
            f_c: self.f_c,
            f_s: self.f_s,
            c_s: self.c_s,
            delta: self.delta,
        }
    }
}

/// The quality of one direction's fit (`[fit.up]`, `[fit.down]`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FitQuality {
    pub samples: u64,
    pub r2: f64,
    pub rmse_n: f64,
    pub nrmse: f64,
    /// Area of the friction-velocity hysteresis loop of the data, N·m/s.
    pub loop_area_w: f64,
    pub f_v_se: f64,
    pub f_c_se: f64,
    pub f_s_se: f64,
    pub c_s_se: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau_s_se: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FitSection {
    /// `static` or `memory`.
    pub model: String,
    /// The logs the fit was made from.
    #[serde(default)]
    pub logs: Vec<String>,
    pub up: FitQuality,
    pub down: FitQuality,
}

/// The file `eha friction-id fit` writes and the controller reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrictionFile {
    pub up: FrictionFileSet,
    pub down: FrictionFileSet,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitSection>,
}

impl FrictionFile {
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: origin.clone(),
            source,
        })?;
        let file: FrictionFile = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: origin.clone(),
            message: one_line(&e.to_string()),
        })?;
        file.sets()
            .validate("")
            .map_err(|source| ConfigError::Invalid {
                path: origin,
                source,
            })?;
        Ok(file)
    }

    pub fn sets(&self) -> FrictionSets {
        FrictionSets {
            up: self.up.set(),
            down: self.down.set(),
        }
    }
}
