//! The parameter protocol's store: named values with defaults and bounds,
//! encoded as PX4 does (integers bytewise in the float field) or as
//! ArduPilot does (every value cast to float).

use mavlink::dialects::common::{MavParamType, PARAM_VALUE_DATA};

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

/// How integers travel in PARAM_VALUE.param_value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamEncoding {
    /// PX4: the integer's bytes reinterpreted as the float.
    Bytewise,
    /// ArduPilot: the integer converted to a float.
    CCast,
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
    encoding: ParamEncoding,
}

impl Params {
    pub fn new(defs: &'static [ParamDef], encoding: ParamEncoding) -> Params {
        Params {
            defs,
            values: defs.iter().map(|d| d.default).collect(),
            encoding,
        }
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

    /// Set from the wire form (decoding integers per the encoding).
    pub fn set_wire(&mut self, name: &str, wire: f32) -> Result<usize, ParamError> {
        let i = self.index_of(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        let d = self.defs[i];
        let value = match (d.kind, self.encoding) {
            (ParamKind::Int, ParamEncoding::Bytewise) => i32::from_le_bytes(wire.to_le_bytes()) as f64,
            (ParamKind::Int, ParamEncoding::CCast) => (wire as f64).round(),
            (ParamKind::Float, _) => wire as f64,
        };
        self.set_index(i, value)?;
        Ok(i)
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

    /// PARAM_VALUE for index `i`.
    pub fn value_message(&self, i: usize) -> Option<PARAM_VALUE_DATA> {
        let d = self.defs.get(i)?;
        let v = self.values[i];
        let (param_value, param_type) = match (d.kind, self.encoding) {
            (ParamKind::Float, _) => (v as f32, MavParamType::MAV_PARAM_TYPE_REAL32),
            (ParamKind::Int, ParamEncoding::Bytewise) => (f32::from_le_bytes((v as i32).to_le_bytes()), MavParamType::MAV_PARAM_TYPE_INT32),
            (ParamKind::Int, ParamEncoding::CCast) => (v as f32, MavParamType::MAV_PARAM_TYPE_INT32),
        };
        Some(PARAM_VALUE_DATA {
            param_value,
            param_count: self.defs.len() as u16,
            param_index: i as u16,
            param_id: d.name.into(),
            param_type,
        })
    }
}

/// The name in a PARAM_* message's 16-byte id (NUL-padded, maybe unterminated).
pub fn param_name(id: &[u8]) -> String {
    let end = id.iter().position(|b| *b == 0).unwrap_or(id.len());
    String::from_utf8_lossy(&id[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    const DEFS: &[ParamDef] = &[
        ParamDef::float("COM_OF_LOSS_T", 1.0, 0.0, 60.0),
        ParamDef::int("COM_OBL_RC_ACT", 0.0, 0.0, 7.0),
    ];

    #[test]
    fn bytewise_integers_round_trip() {
        let mut p = Params::new(DEFS, ParamEncoding::Bytewise);
        let wire = f32::from_le_bytes(5i32.to_le_bytes());
        assert_eq!(p.set_wire("COM_OBL_RC_ACT", wire), Ok(1));
        assert_eq!(p.get("COM_OBL_RC_ACT"), 5.0);
        let m = p.value_message(1).unwrap();
        assert_eq!(m.param_value.to_bits(), 5);
        assert_eq!(m.param_type, MavParamType::MAV_PARAM_TYPE_INT32);
        assert_eq!(param_name(&m.param_id[..]), "COM_OBL_RC_ACT");
        assert_eq!(m.param_count, 2);
    }

    #[test]
    fn ccast_and_bounds() {
        let mut p = Params::new(DEFS, ParamEncoding::CCast);
        assert_eq!(p.set_wire("COM_OBL_RC_ACT", 4.0), Ok(1));
        assert_eq!(p.value_message(1).unwrap().param_value, 4.0);
        assert!(matches!(p.set("COM_OF_LOSS_T", 99.0), Err(ParamError::OutOfRange { .. })));
        assert!(matches!(p.set("COM_OF_LOSS_T", f64::NAN), Err(ParamError::OutOfRange { .. })));
        assert!(matches!(p.set("NOPE", 1.0), Err(ParamError::Unknown(_))));
        assert_eq!(p.get("COM_OF_LOSS_T"), 1.0);
        assert!(p.get("NOPE").is_nan());
        assert!(p.value_message(2).is_none());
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
