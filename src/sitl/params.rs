//! The firmware's parameter store: named values with defaults and bounds.
//! How they travel on the wire (PARAM_VALUE, PX4's bytewise integers,
//! ArduPilot's casts) is the MAVLink front-end's business
//! ([`super::mavlink::params`]).

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    Float,
    Int,
}

/// One parameter the vehicle honours.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamDef {
    pub name: &'static str,
    pub default: f64,
    pub kind: ParamKind,
    pub min: f64,
    pub max: f64,
    pub read_only: bool,
}

impl ParamDef {
    pub const fn float(name: &'static str, default: f64, min: f64, max: f64) -> ParamDef {
        ParamDef {
            name,
            default,
            kind: ParamKind::Float,
            min,
            max,
            read_only: false,
        }
    }

    pub const fn int(name: &'static str, default: f64, min: f64, max: f64) -> ParamDef {
        ParamDef {
            name,
            default,
            kind: ParamKind::Int,
            min,
            max,
            read_only: false,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("no parameter {0:?}")]
    Unknown(String),
    #[error("parameter {0} is read-only")]
    ReadOnly(&'static str),
    #[error("parameter {name} = {value}: outside [{min}, {max}]")]
    OutOfRange {
        name: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
}

#[derive(Debug, Clone)]
pub struct Params {
    defs: &'static [ParamDef],
    values: Vec<f64>,
}

impl Params {
    pub fn new(defs: &'static [ParamDef]) -> Params {
        Params {
            defs,
            values: defs.iter().map(|d| d.default).collect(),
        }
    }

    /// Definition and value at index `i`.
    pub fn entry(&self, i: usize) -> Option<(&ParamDef, f64)> {
        Some((self.defs.get(i)?, self.values[i]))
    }

    pub fn len(&self) -> usize {
        self.defs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.defs.is_empty()
    }

    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.defs.iter().position(|d| d.name == name)
    }

    /// Value of a parameter this flavour defines; a name it does not define
    /// is a programming error caught by the unit tests, so it reads as NaN
    /// rather than panicking at run time.
    pub fn get(&self, name: &str) -> f64 {
        self.index_of(name).map_or(f64::NAN, |i| self.values[i])
    }

    /// Set by name with a plain value.
    pub fn set(&mut self, name: &str, value: f64) -> Result<usize, ParamError> {
        let i = self.index_of(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        self.set_index(i, value)?;
        Ok(i)
    }

    fn set_index(&mut self, i: usize, value: f64) -> Result<(), ParamError> {
        let d = self.defs[i];
        if d.read_only {
            return Err(ParamError::ReadOnly(d.name));
        }
        if !(value.is_finite() && value >= d.min && value <= d.max) {
            return Err(ParamError::OutOfRange {
                name: d.name,
                value,
                min: d.min,
                max: d.max,
            });
        }
        self.values[i] = value;
        Ok(())
    }

    /// Overwrite a read-only value (the vehicle's own system id).
    pub fn force(&mut self, name: &str, value: f64) {
        if let Some(i) = self.index_of(name) {
            self.values[i] = value;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DEFS: &[ParamDef] = &[
        ParamDef::float("COM_OF_LOSS_T", 1.0, 0.0, 60.0),
        ParamDef::int("COM_OBL_RC_ACT", 0.0, 0.0, 7.0),
    ];

    #[test]
    fn bounds() {
        let mut p = Params::new(DEFS);
        assert!(matches!(p.set("COM_OF_LOSS_T", 99.0), Err(ParamError::OutOfRange { .. })));
        assert!(matches!(p.set("COM_OF_LOSS_T", f64::NAN), Err(ParamError::OutOfRange { .. })));
        assert!(matches!(p.set("NOPE", 1.0), Err(ParamError::Unknown(_))));
        assert_eq!(p.get("COM_OF_LOSS_T"), 1.0);
        assert!(p.get("NOPE").is_nan());
        assert!(p.entry(2).is_none());
    }

    #[test]
    fn shipped_tables_are_consistent() {
        for defs in [super::super::px4::PARAMS, super::super::ardupilot::PARAMS] {
            for d in defs {
                assert!(d.name.len() <= 16, "{}", d.name);
                assert!(d.min <= d.default && d.default <= d.max, "{}", d.name);
            }
        }
    }
}
