//! Key-by-key differences between two values as JSON: what `train` names when a run directory
//! holds another run, what an experiment names when finished cells no longer match their file,
//! and what `lmbope experiment diff` prints.

use serde::Serialize;

/// The dotted keys (`config.planner.kappa`) whose values differ between `a` and `b`, each as
/// `key: A -> B` (`null` where one side lacks the key), in key order.
pub fn differing_keys<A: Serialize, B: Serialize>(a: &A, b: &B) -> Vec<String> {
    match (serde_json::to_value(a), serde_json::to_value(b)) {
        (Ok(x), Ok(y)) => {
            let mut out = Vec::new();
            walk("", &x, &y, &mut out);
            out
        }
        _ => vec!["(the values do not serialise as JSON)".into()],
    }
}

fn walk(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value::Object;
    match (a, b) {
        (Object(x), Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            let null = serde_json::Value::Null;
            for k in keys {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                walk(
                    &p,
                    x.get(k).unwrap_or(&null),
                    y.get(k).unwrap_or(&null),
                    out,
                );
            }
        }
        _ if a != b => out.push(format!("{path}: {a} -> {b}")),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_keys_are_named_with_both_values() {
        let a = serde_json::json!({"config": {"planner": {"kappa": 3.0, "n": 1}}, "x": [1]});
        let b = serde_json::json!({"config": {"planner": {"kappa": 2.0, "n": 1}}, "y": true});
        assert_eq!(
            differing_keys(&a, &b),
            [
                "config.planner.kappa: 3.0 -> 2.0",
                "x: [1] -> null",
                "y: null -> true"
            ]
        );
        assert!(differing_keys(&a, &a).is_empty());
    }
}
