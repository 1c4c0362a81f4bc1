//! PX4's events (MAVLink EVENT, id 410) in words.
//!
//! PX4 reports its health and arming checks ("Preflight Fail: heading
//! estimate not stable") through the events interface: each EVENT carries a
//! 32-bit id, `(component << 24) | sub id`, and up to 40 bytes of packed
//! little-endian arguments. The texts are not on the wire; they ship with
//! the build as event metadata (`etc/extras/all_events.json.xz`), from which
//! `generate.py` wrote `table.rs` (PX4 main, 2026-03, the firmware in
//! `../shared/autopilots`). An id the table does not know is still shown,
//! as its number, so a newer firmware's reason is never lost.

mod table;

/// Wire type of one event argument.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arg {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F32,
}

impl Arg {
    fn size(self) -> usize {
        match self {
            Arg::U8 | Arg::I8 => 1,
            Arg::U16 | Arg::I16 => 2,
            Arg::U32 | Arg::I32 | Arg::F32 => 4,
            Arg::U64 | Arg::I64 => 8,
        }
    }

    /// The value at the start of `b` (which holds at least `size()` bytes).
    fn read(self, b: &[u8]) -> f64 {
        let mut w = [0u8; 8];
        w[..self.size()].copy_from_slice(&b[..self.size()]);
        match self {
            Arg::U8 => w[0] as f64,
            Arg::I8 => w[0] as i8 as f64,
            Arg::U16 => u16::from_le_bytes([w[0], w[1]]) as f64,
            Arg::I16 => i16::from_le_bytes([w[0], w[1]]) as f64,
            Arg::U32 => u32::from_le_bytes([w[0], w[1], w[2], w[3]]) as f64,
            Arg::I32 => i32::from_le_bytes([w[0], w[1], w[2], w[3]]) as f64,
            Arg::F32 => f32::from_le_bytes([w[0], w[1], w[2], w[3]]) as f64,
            Arg::U64 => u64::from_le_bytes(w) as f64,
            Arg::I64 => i64::from_le_bytes(w) as f64,
        }
    }
}

/// An event's metadata: name and message template.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventInfo {
    pub id: u32,
    pub name: &'static str,
    pub message: &'static str,
    pub args: &'static [Arg],
}

/// The metadata of event `id`, if this build's table has it.
pub fn lookup(id: u32) -> Option<EventInfo> {
    let rows = table::EVENTS;
    rows.binary_search_by_key(&id, |r| r.0).ok().map(|i| {
        let (id, name, message, args) = rows[i];
        EventInfo { id, name, message, args }
    })
}

/// Whether an event's `log_levels` byte says error or worse (its external
/// level, the low 4 bits, at most 3): what blocks arming, not a note.
pub fn is_error(log_levels: u8) -> bool {
    log_levels & 0x0f <= 3
}

/// Whether the event belongs to the health and arming checks (the reasons
/// an arm command is refused).
pub fn is_arming_check(id: u32) -> bool {
    lookup(id).is_some_and(|e| e.name.starts_with("check_"))
}

/// The event in words: its message with the arguments filled in, or
/// `event 0x........` for an id the table does not know.
pub fn describe(id: u32, arguments: &[u8]) -> String {
    let Some(info) = lookup(id) else {
        return format!("event {id:#010x}");
    };
    let mut values = Vec::with_capacity(info.args.len());
    let mut at = 0;
    for a in info.args {
        if at + a.size() > arguments.len() {
            break;
        }
        values.push(a.read(&arguments[at..]));
        at += a.size();
    }
    fill(info.message, &values)
}

/// Fill `{N}` / `{N:.P}` / `{N:.Punit}` (1-based argument N) and drop the
/// metadata's markup tags (`<param>X</param>` shows as X).
fn fill(template: &str, values: &[f64]) -> String {
    let mut out = String::with_capacity(template.len() + 16);
    let mut rest = template;
    while let Some(i) = rest.find(['{', '<']) {
        out.push_str(&rest[..i]);
        let tail = &rest[i..];
        let close = if tail.starts_with('{') { '}' } else { '>' };
        let Some(j) = tail.find(close) else {
            out.push_str(tail);
            return out;
        };
        if close == '}' {
            out.push_str(&placeholder(&tail[1..j], values));
        }
        rest = &tail[j + 1..];
    }
    out.push_str(rest);
    out
}

/// `N`, then an optional `:`, precision `.P` and unit (`1m_v`, `3:.1`, `1:.1m/s`).
fn placeholder(spec: &str, values: &[f64]) -> String {
    let digits = spec.chars().take_while(|c| c.is_ascii_digit()).count();
    let (index, format) = spec.split_at(digits);
    let format = format.strip_prefix(':').unwrap_or(format);
    let Some(v) = index
        .parse::<usize>()
        .ok()
        .and_then(|n| n.checked_sub(1))
        .and_then(|n| values.get(n))
    else {
        return format!("{{{spec}}}");
    };
    let (precision, unit) = match format.strip_prefix('.') {
        Some(p) => {
            let digits = p.chars().take_while(|c| c.is_ascii_digit()).count();
            (p[..digits].parse::<usize>().ok(), &p[digits..])
        }
        None => (None, format),
    };
    let unit = unit.strip_suffix("_v").unwrap_or(unit);
    let number = match precision {
        Some(p) => format!("{v:.p$}"),
        None => format!("{v}"),
    };
    if unit.is_empty() {
        number
    } else {
        format!("{number} {unit}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_sorted_for_binary_search() {
        assert!(table::EVENTS.windows(2).all(|w| w[0].0 < w[1].0));
        assert!(table::EVENTS.len() > 300);
    }

    #[test]
    fn px4_heading_check_reads_as_its_message() {
        // What PX4 SIH sends for the first ~15 s after boot.
        let info = lookup(0x01fd_f2ed).expect("in the table");
        assert_eq!(info.name, "check_estimator_heading_not_stable");
        assert!(is_arming_check(info.id));
        assert_eq!(describe(info.id, &[0; 40]), "Heading estimate not stable");
    }

    #[test]
    fn arguments_are_filled_with_precision_and_unit() {
        assert_eq!(fill("CPU load too high: {3:.1}%", &[0.0, 0.0, 93.25]), "CPU load too high: 93.2%");
        assert_eq!(fill("drift {1:.1m/s}", &[0.26]), "drift 0.3 m/s");
        assert_eq!(fill("height {1m_v}", &[2.0]), "height 2 m");
        assert_eq!(fill("set <param>COM_ARM_WO_GPS</param>", &[]), "set COM_ARM_WO_GPS");
        // A missing argument keeps its placeholder; a broken template is kept as is.
        assert_eq!(fill("{4} left", &[1.0]), "{4} left");
        assert_eq!(fill("open {1", &[1.0]), "open {1");
    }

    #[test]
    fn unknown_ids_and_short_arguments_never_fail() {
        assert_eq!(describe(0xdead_beef, &[]), "event 0xdeadbeef");
        let float_check = table::EVENTS.iter().find(|r| r.3.contains(&Arg::F32) && r.2.contains('{')).unwrap();
        let s = describe(float_check.0, &[1, 2]);
        assert!(!s.is_empty());
    }
}
