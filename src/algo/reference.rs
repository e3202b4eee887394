//! The configuration reference: every key of a training config file ([`TrainConfig`]) with
//! its type, each algorithm's preset value and its documentation, generated from the config
//! structs themselves (their JSON schema, doc comments included), so the reference cannot
//! drift from the code. `lmbope config-reference` writes it to `docs/guide/configuration.md`.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde_json::Value;

use super::{ALGOS, Algo, TrainConfig};
use crate::planner::{KAPPA_DEFAULT, MAX_HORIZON, MAX_ROLLOUTS, PRUNE_MIN_KEPT_DEFAULT};

/// One key of the reference.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceKey {
    /// Dotted path, as in a config file (`planner.kappa`).
    pub key: String,
    /// What values it takes (`integer`, `true / false`, `"spread" / "raw"`, ...).
    pub kind: String,
    /// Each algorithm's preset value, grouped: (value, the algorithms with it). A key the
    /// preset leaves unset is `absent`.
    pub presets: Vec<(String, Vec<Algo>)>,
    /// The field's doc comment, on one line.
    pub doc: String,
}

/// The schema behind a `$ref` (`#/$defs/Name`), or the schema itself.
fn resolve<'a>(schema: &'a Value, defs: &'a Value) -> &'a Value {
    match schema.get("$ref").and_then(Value::as_str) {
        Some(r) => r
            .strip_prefix("#/$defs/")
            .and_then(|name| defs.get(name))
            .unwrap_or(schema),
        None => schema,
    }
}

/// The object schema a property holds (a config section), through a `$ref`.
fn object_of<'a>(schema: &'a Value, defs: &'a Value) -> Option<&'a Value> {
    let s = resolve(schema, defs);
    s.get("properties").is_some().then_some(s)
}

/// What values a schema takes, in words.
fn kind_of(schema: &Value, defs: &Value) -> String {
    let s = resolve(schema, defs);
    if let Some(values) = s.get("enum").and_then(Value::as_array) {
        return values
            .iter()
            .map(|v| format!("`{v}`"))
            .collect::<Vec<_>>()
            .join(" / ");
    }
    if let Some(v) = s.get("const") {
        return format!("`{v}`");
    }
    for key in ["oneOf", "anyOf"] {
        if let Some(alts) = s.get(key).and_then(Value::as_array) {
            let nullable = alts
                .iter()
                .any(|a| a.get("type").and_then(Value::as_str) == Some("null"));
            let kinds: Vec<String> = alts
                .iter()
                .filter(|a| a.get("type").and_then(Value::as_str) != Some("null"))
                .map(|a| kind_of(a, defs))
                .collect();
            let mut text = kinds.join(" / ");
            if nullable {
                text.push_str(" or absent");
            }
            return text;
        }
    }
    let types: Vec<&str> = match s.get("type") {
        Some(Value::String(t)) => vec![t.as_str()],
        Some(Value::Array(ts)) => ts.iter().filter_map(Value::as_str).collect(),
        _ => Vec::new(),
    };
    let nullable = types.contains(&"null");
    let mut words: Vec<String> = types
        .iter()
        .filter(|t| **t != "null")
        .map(|t| match *t {
            "integer" => "integer".to_string(),
            "number" => "number".to_string(),
            "boolean" => "true / false".to_string(),
            "string" => "string".to_string(),
            "array" => match s.get("items") {
                Some(items) => format!("list of {}", kind_of(items, defs)),
                None => "list".to_string(),
            },
            "object" => "table".to_string(),
            other => other.to_string(),
        })
        .collect();
    if words.is_empty() {
        words.push("any".into());
    }
    let mut text = words.join(" / ");
    if nullable {
        text.push_str(" or absent");
    }
    text
}

/// A doc comment on one line, its intra-doc links as code and the constants it names with
/// their values.
fn doc_line(doc: &str) -> String {
    let consts = [
        ("KAPPA_DEFAULT", format!("{KAPPA_DEFAULT:?}")),
        ("MAX_ROLLOUTS", MAX_ROLLOUTS.to_string()),
        ("MAX_HORIZON", MAX_HORIZON.to_string()),
        ("PRUNE_MIN_KEPT_DEFAULT", PRUNE_MIN_KEPT_DEFAULT.to_string()),
    ];
    let mut text = doc.split_whitespace().collect::<Vec<_>>().join(" ");
    for (name, value) in &consts {
        text = text.replace(&format!("[`{name}`]"), value);
    }
    // [`a::b::C::d`] -> `C::d`: the item's own name is what a reader can look up.
    let mut out = String::with_capacity(text.len());
    let mut rest = text.as_str();
    while let Some(i) = rest.find("[`") {
        out.push_str(&rest[..i]);
        let after = &rest[i + 2..];
        match after.find("`]") {
            Some(j) => {
                let path = &after[..j];
                let parts: Vec<&str> = path.split("::").collect();
                let keep = if parts.len() > 2 {
                    parts[parts.len() - 2..].join("::")
                } else {
                    path.to_string()
                };
                out.push('`');
                out.push_str(&keep);
                out.push('`');
                rest = &after[j + 2..];
            }
            None => {
                out.push_str("[`");
                rest = after;
            }
        }
    }
    out.push_str(rest);
    out.replace('|', "\\|")
}

/// A preset's value at `key` as a config file writes it. A key the saved config leaves out
/// (an unset option, a false switch) takes the field's default from the schema, and a switch
/// that is saved only when set is false; `absent` where it is unset.
fn value_text(preset: &Value, key: &str, prop: &Value) -> String {
    let mut v = Some(preset);
    for part in key.split('.') {
        v = v.and_then(|x| x.get(part));
    }
    let switch = prop.get("type").and_then(Value::as_str) == Some("boolean");
    match v.or(prop.get("default")) {
        None if switch => "false".into(),
        None => match left_out_at_default(key) {
            Some(d) => d,
            None => "absent".into(),
        },
        Some(Value::Null) => "absent".into(),
        Some(other) => other.to_string(),
    }
}

/// The value of a key that saved configs leave out while it holds its default (so that
/// configs saved before the key existed still match): the schema carries no default for it.
/// A test fails for a key that is left out and missing here.
fn left_out_at_default(key: &str) -> Option<String> {
    let planner = crate::planner::PlannerConfig::default();
    match key.rsplit('.').next()? {
        "bandit_min_rollouts" => Some(planner.bandit_min_rollouts.to_string()),
        "prune_min_kept" => Some(planner.prune_min_kept.to_string()),
        _ => None,
    }
}

fn walk(
    schema: &Value,
    defs: &Value,
    prefix: &str,
    presets: &[(Algo, Value)],
    out: &mut Vec<ReferenceKey>,
) {
    let Some(props) = schema.get("properties").and_then(Value::as_object) else {
        return;
    };
    for (name, prop) in props {
        let key = if prefix.is_empty() {
            name.clone()
        } else {
            format!("{prefix}.{name}")
        };
        if let Some(obj) = object_of(prop, defs) {
            walk(obj, defs, &key, presets, out);
            continue;
        }
        let doc = prop
            .get("description")
            .or_else(|| resolve(prop, defs).get("description"))
            .and_then(Value::as_str)
            .unwrap_or("");
        let mut grouped: Vec<(String, Vec<Algo>)> = Vec::new();
        for (algo, p) in presets {
            let v = value_text(p, &key, prop);
            match grouped.iter_mut().find(|(x, _)| *x == v) {
                Some((_, algos)) => algos.push(*algo),
                None => grouped.push((v, vec![*algo])),
            }
        }
        out.push(ReferenceKey {
            key,
            kind: kind_of(prop, defs),
            presets: grouped,
            doc: doc_line(doc),
        });
    }
}

/// Every key of [`TrainConfig`], sections in the struct's order of first appearance and keys
/// in name order within each.
pub fn train_config_keys() -> Vec<ReferenceKey> {
    let schema = schemars::schema_for!(TrainConfig);
    let root = schema.as_value();
    let defs = root.get("$defs").cloned().unwrap_or(Value::Null);
    let presets: Vec<(Algo, Value)> = ALGOS
        .iter()
        .map(|&a| {
            let v = serde_json::to_value(TrainConfig::preset(a)).unwrap_or(Value::Null);
            (a, v)
        })
        .collect();
    let mut keys = Vec::new();
    walk(root, &defs, "", &presets, &mut keys);
    keys
}

fn presets_text(presets: &[(String, Vec<Algo>)]) -> String {
    if presets.len() == 1 {
        return format!("`{}`", presets[0].0);
    }
    presets
        .iter()
        .map(|(v, algos)| {
            let names: Vec<&str> = algos.iter().map(|a| a.name()).collect();
            format!("`{v}` ({})", names.join(", "))
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// The reference as a markdown page: one table per section (the top level first).
pub fn train_config_reference() -> String {
    let keys = train_config_keys();
    let mut sections: BTreeMap<String, Vec<&ReferenceKey>> = BTreeMap::new();
    for k in &keys {
        let section = match k.key.split_once('.') {
            Some((s, _)) => s.to_string(),
            None => String::new(),
        };
        sections.entry(section).or_default().push(k);
    }
    let mut md = String::from(
        "# Configuration reference\n\n\
         [Back to the README](../../README.md)\n\n\
         Every key of a training config file (`lmbope train --config FILE`, an experiment's \
         `[defaults]` and its variants' `config`), generated by `lmbope config-reference` from \
         the documented config structs (`lmbope::algo::TrainConfig` and its sections); a test \
         fails when this page and the code differ. A file is laid over the algorithm's preset: \
         the preset column gives each algorithm's value (`absent`: unset). Unknown keys are \
         refused with the list of valid ones, and every value is checked against its range \
         before any work.\n",
    );
    for (section, keys) in &sections {
        let title = if section.is_empty() {
            "Top level".to_string()
        } else {
            format!("`[{section}]`")
        };
        let _ = write!(
            md,
            "\n## {title}\n\n| key | takes | preset | what it is |\n|---|---|---|---|\n"
        );
        for k in keys {
            let _ = writeln!(
                md,
                "| `{}` | {} | {} | {} |",
                k.key,
                k.kind.replace('|', "\\|"),
                presets_text(&k.presets).replace('|', "\\|"),
                k.doc
            );
        }
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_a_config_file_may_set_is_in_the_reference() {
        let keys = train_config_keys();
        let names: Vec<&str> = keys.iter().map(|k| k.key.as_str()).collect();
        for k in [
            "seed",
            "planner.kappa",
            "planner.extrinsic_beta",
            "arms.k_q",
            "latent.latent_dim",
            "fqe.target_residual",
            "ensemble.fit.learning_rate",
            "stage_split_seeds.model",
            "bc.fixed_std",
        ] {
            assert!(names.contains(&k), "{k} missing from {names:?}");
        }
        // Sections are walked into, never listed as keys of their own.
        assert!(!names.contains(&"planner") && !names.contains(&"ensemble.fit"));
        let kq = keys.iter().find(|k| k.key == "arms.k_q").expect("arms.k_q");
        // K_Q differs by preset: MOPP's 10 is not the latent planners' value.
        assert!(kq.presets.len() > 1, "{kq:?}");
        assert!(
            kq.presets
                .iter()
                .any(|(v, algos)| v == "10" && algos == &[Algo::Mopp])
        );
        let kappa = keys
            .iter()
            .find(|k| k.key == "planner.kappa")
            .expect("kappa");
        assert!(kappa.doc.contains("Default 3.0"), "{}", kappa.doc);
    }

    #[test]
    fn only_a_key_that_may_be_unset_reads_absent() {
        for k in train_config_keys() {
            if !k.kind.contains("or absent") {
                assert!(
                    k.presets.iter().all(|(v, _)| v != "absent"),
                    "{} reads absent but takes {}: add it to left_out_at_default",
                    k.key,
                    k.kind
                );
            }
        }
    }

    #[test]
    fn doc_links_read_as_code_and_constants_as_values() {
        assert_eq!(
            doc_line("Valid: 1 to [`MAX_ROLLOUTS`].\n  See [`crate::algo::TrainConfig::preset`]."),
            format!("Valid: 1 to {MAX_ROLLOUTS}. See `TrainConfig::preset`.")
        );
    }
}
