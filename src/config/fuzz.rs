//! Property-test support shared by the loaders' tests: every numeric leaf
//! of a TOML template, replaced by random and extreme values.

use proptest::prelude::*;
use toml::Value;

/// Paths (`["plant", "ku", "2"]`) of every number in `t`.
pub fn numeric_leaves(t: &toml::Table) -> Vec<Vec<String>> {
    fn walk(v: &Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
        match v {
            Value::Integer(_) | Value::Float(_) => out.push(path.clone()),
            Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    path.push(i.to_string());
                    walk(x, path, out);
                    path.pop();
                }
            }
            Value::Table(t) => {
                for (k, x) in t {
                    path.push(k.clone());
                    walk(x, path, out);
                    path.pop();
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk(&Value::Table(t.clone()), &mut Vec::new(), &mut out);
    out
}

/// Replace the leaf at `path` by `v`.
pub fn set_leaf(t: &mut toml::Table, path: &[String], v: Value) {
    let mut cur: &mut Value = t.get_mut(&path[0]).expect("leaf path");
    for k in &path[1..] {
        cur = match cur {
            Value::Table(t) => t.get_mut(k).expect("leaf path"),
            Value::Array(a) => &mut a[k.parse::<usize>().expect("index")],
            _ => unreachable!("a leaf has no children"),
        };
    }
    *cur = v;
}

/// Random and extreme numbers, as a float or an integer.
pub fn number() -> impl Strategy<Value = Value> {
    prop_oneof![
        prop::sample::select(vec![
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            0.0,
            -0.0,
            1e20,
            -1e20,
            1e300,
            -1e300,
            f64::MAX,
            f64::MIN,
            f64::MIN_POSITIVE,
            5e-324,
            1e-9,
            -1.0,
            0.5,
            1.0,
            2.0,
            1e6,
            86_400.0,
            86_400.000_001,
        ])
        .prop_map(Value::Float),
        any::<f64>().prop_map(Value::Float),
        (-1e4f64..1e4).prop_map(Value::Float),
        prop::sample::select(vec![0i64, -1, 1, 255, 256, 65_535, 65_536, u32::MAX as i64 + 1, i64::MAX, i64::MIN]).prop_map(Value::Integer),
        (-300i64..300).prop_map(Value::Integer),
    ]
}

/// `template` with one to three numeric leaves replaced.
pub fn mutated(template: &'static str) -> impl Strategy<Value = String> {
    let base: toml::Table = toml::from_str(template).expect("template parses");
    let leaves = numeric_leaves(&base);
    assert!(!leaves.is_empty());
    prop::collection::vec((0..leaves.len(), number()), 1..=3).prop_map(move |edits| {
        let mut t = base.clone();
        for (i, v) in edits {
            set_leaf(&mut t, &leaves[i], v);
        }
        toml::to_string(&t).expect("a table serialises")
    })
}

/// A refusal names the key, the value and the reason (parse errors,
/// such as a float for an integer key, quote the line that holds it).
pub fn assert_refusal_is_explained(e: &super::ConfigError) {
    match e {
        super::ConfigError::Invalid { key, value, reason, .. } => {
            assert!(!key.is_empty() && !value.is_empty() && !reason.is_empty(), "{e}")
        }
        super::ConfigError::Parse { message, .. } => assert!(!message.is_empty(), "{e}"),
        super::ConfigError::Read { .. } => panic!("no file is read here: {e}"),
    }
}
