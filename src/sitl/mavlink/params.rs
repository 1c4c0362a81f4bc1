//! The parameter protocol over the firmware's store: PARAM_VALUE encoded as
//! PX4 does (integers bytewise in the float field) or as ArduPilot does
//! (every value cast to float). Names in PARAM_* ids are
//! [`crate::codec::mavlink::param_name`].

use crate::sitl::params::{ParamError, ParamKind, Params};
use mavlink::dialects::common::{MavParamType, PARAM_VALUE_DATA};

/// How integers travel in PARAM_VALUE.param_value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamEncoding {
    /// PX4: the integer's bytes reinterpreted as the float.
    Bytewise,
    /// ArduPilot: the integer converted to a float.
    CCast,
}

impl ParamEncoding {
    /// The value a PARAM_SET's float carries for parameter `name`.
    pub fn decode(self, params: &Params, name: &str, wire: f32) -> Result<f64, ParamError> {
        let i = params.index_of(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        let kind = params.entry(i).map_or(ParamKind::Float, |(d, _)| d.kind);
        Ok(match (kind, self) {
            (ParamKind::Int, ParamEncoding::Bytewise) => i32::from_le_bytes(wire.to_le_bytes()) as f64,
            (ParamKind::Int, ParamEncoding::CCast) => (wire as f64).round(),
            (ParamKind::Float, _) => wire as f64,
        })
    }

    /// PARAM_VALUE for index `i`.
    pub fn value_message(self, params: &Params, i: usize) -> Option<PARAM_VALUE_DATA> {
        let (d, v) = params.entry(i)?;
        let (param_value, param_type) = match (d.kind, self) {
            (ParamKind::Float, _) => (v as f32, MavParamType::MAV_PARAM_TYPE_REAL32),
            (ParamKind::Int, ParamEncoding::Bytewise) => (f32::from_le_bytes((v as i32).to_le_bytes()), MavParamType::MAV_PARAM_TYPE_INT32),
            (ParamKind::Int, ParamEncoding::CCast) => (v as f32, MavParamType::MAV_PARAM_TYPE_INT32),
        };
        Some(PARAM_VALUE_DATA {
            param_value,
            param_count: params.len() as u16,
            param_index: i as u16,
            param_id: d.name.into(),
            param_type,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::mavlink::param_name;
    use crate::sitl::params::ParamDef;

    const DEFS: &[ParamDef] = &[
        ParamDef::float("COM_OF_LOSS_T", 1.0, 0.0, 60.0),
        ParamDef::int("COM_OBL_RC_ACT", 0.0, 0.0, 7.0),
    ];

    fn set_wire(p: &mut Params, e: ParamEncoding, name: &str, wire: f32) -> Result<usize, ParamError> {
        let value = e.decode(p, name, wire)?;
        p.set(name, value)
    }

    #[test]
    fn bytewise_integers_round_trip() {
        let mut p = Params::new(DEFS);
        let e = ParamEncoding::Bytewise;
        let wire = f32::from_le_bytes(5i32.to_le_bytes());
        assert_eq!(set_wire(&mut p, e, "COM_OBL_RC_ACT", wire), Ok(1));
        assert_eq!(p.get("COM_OBL_RC_ACT"), 5.0);
        let m = e.value_message(&p, 1).unwrap();
        assert_eq!(m.param_value.to_bits(), 5);
        assert_eq!(m.param_type, MavParamType::MAV_PARAM_TYPE_INT32);
        assert_eq!(param_name(&m.param_id[..]), "COM_OBL_RC_ACT");
        assert_eq!(m.param_count, 2);
    }

    #[test]
    fn ccast() {
        let mut p = Params::new(DEFS);
        let e = ParamEncoding::CCast;
        assert_eq!(set_wire(&mut p, e, "COM_OBL_RC_ACT", 4.0), Ok(1));
        assert_eq!(e.value_message(&p, 1).unwrap().param_value, 4.0);
        assert!(matches!(set_wire(&mut p, e, "NOPE", 1.0), Err(ParamError::Unknown(_))));
        assert!(e.value_message(&p, 2).is_none());
    }
}
