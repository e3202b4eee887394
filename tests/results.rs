//! `lmbope results`: the committed results page is what the kept results make, and the paper's
//! numbers it reads are the paper's.

use std::process::Command;

use lmbope::experiment::results_page::{PaperTable, TABLE1_VARIANTS};

use crate::util::repo;

fn results(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lmbope"))
        .arg("results")
        .args(args)
        .current_dir(repo())
        .output()
        .expect("the lmbope binary runs")
}

#[test]
fn the_committed_results_page_is_what_the_kept_results_make() {
    let out = results(&["--check"]);
    assert!(
        out.status.success(),
        "docs/results.md is out of date (run `lmbope results`): {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_readme_without_the_claims_block_is_named() {
    let dir = tempfile::tempdir().expect("temp dir");
    let readme = dir.path().join("README.md");
    std::fs::write(&readme, "# a README without the block\n").expect("write");
    let page = dir.path().join("results.md");
    let out = results(&[
        "--out",
        page.to_str().expect("utf-8 path"),
        "--readme",
        readme.to_str().expect("utf-8 path"),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("README.md") && err.contains("<!-- results:claims -->"),
        "{err}"
    );
    assert!(
        !page.exists(),
        "nothing is written when the README cannot take the block"
    );
}

#[test]
fn a_page_that_drifted_is_named_with_its_first_differing_line() {
    let dir = tempfile::tempdir().expect("temp dir");
    let page = dir.path().join("results.md");
    let fresh = results(&[
        "--out",
        page.to_str().expect("utf-8 path"),
        "--readme",
        "none",
    ]);
    assert!(
        fresh.status.success(),
        "{}",
        String::from_utf8_lossy(&fresh.stderr)
    );
    let text = std::fs::read_to_string(&page).expect("written");
    assert!(text.contains("| medium-replay | hopper |"), "{text}");
    std::fs::write(
        &page,
        text.replacen(
            "| medium-replay | hopper |",
            "| medium-replay | hopper (edited) |",
            1,
        ),
    )
    .expect("edit");
    let out = results(&[
        "--check",
        "--out",
        page.to_str().expect("utf-8 path"),
        "--readme",
        "none",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("results.md differs") && err.contains("hopper (edited)"),
        "{err}"
    );
}

#[test]
fn a_manifest_naming_a_missing_kept_folder_is_refused_by_file() {
    let dir = tempfile::tempdir().expect("temp dir");
    let root = repo().join("experiments");
    let manifest = dir.path().join("results.toml");
    std::fs::write(
        &manifest,
        format!(
            "paper = \"{}\"\n[[table1]]\ntask = \"hopper\"\nfile = \"{}\"\nkept = \"nowhere\"\ndata = \"x\"\n",
            root.join("paper/table1.toml").display(),
            root.join("table1.toml").display()
        ),
    )
    .expect("write");
    let out = results(&[
        "--manifest",
        manifest.to_str().expect("utf-8 path"),
        "--out",
        "/dev/null",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("table1.toml") && err.contains("has no cells/"),
        "{err}"
    );
}

/// experiments/paper/table1.toml against the table in the paper's text (tab-separated rows
/// `quality task BC MBOP MOPP L-MBOP-E MBOP-E L-MBOP`, "-" for a blank).
#[test]
fn the_papers_numbers_are_the_papers_table() {
    let paper_txt = repo().join("../shared/seed/L-MBOP-E-paper.txt");
    let Ok(text) = std::fs::read_to_string(&paper_txt) else {
        eprintln!(
            "SKIPPED: the paper's text is missing: {}",
            paper_txt.display()
        );
        return;
    };
    let table = PaperTable::read(&repo().join("experiments/paper/table1.toml")).expect("reads");
    let order = ["bc", "mbop", "mopp", "l-mbop-e", "mbop-e", "l-mbop"];
    let mut seen = 0;
    for line in text.lines() {
        let f: Vec<&str> = line.split('\t').collect();
        let qualities = ["random", "medium", "medium-replay", "med-expert"];
        if f.len() != 8 || !qualities.contains(&f[0]) {
            continue;
        }
        let quality = f[0].replace("med-expert", "medium-expert");
        let row = table
            .rows
            .iter()
            .find(|r| r.quality == quality && r.task == f[1])
            .unwrap_or_else(|| panic!("no row {quality} {}", f[1]));
        for (v, cell) in order.iter().zip(&f[2..]) {
            let want: Option<f64> = (*cell != "-").then(|| cell.parse().expect("a number"));
            assert_eq!(row.scores.get(*v).copied(), want, "{quality} {} {v}", f[1]);
        }
        seen += 1;
    }
    assert_eq!((seen, table.rows.len()), (20, 20));
    assert!(order.iter().all(|v| TABLE1_VARIANTS.contains(v)));
}

#[test]
fn the_committed_configuration_reference_is_what_the_code_makes() {
    let out = Command::new(env!("CARGO_BIN_EXE_lmbope"))
        .args(["config-reference", "--check"])
        .current_dir(repo())
        .output()
        .expect("the lmbope binary runs");
    assert!(
        out.status.success(),
        "docs/guide/configuration.md is out of date (run `lmbope config-reference`): {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The repository's kept results are all of the current layout: none waits for a migration.
#[test]
fn every_kept_result_carries_the_current_schema_version() {
    let out = Command::new(env!("CARGO_BIN_EXE_lmbope"))
        .args(["experiment", "migrate", "--check"])
        .args(
            std::fs::read_dir(repo().join("experiments/results"))
                .expect("kept results")
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.join("cells").is_dir()),
        )
        .current_dir(repo())
        .output()
        .expect("the lmbope binary runs");
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let listed = String::from_utf8_lossy(&out.stdout);
    assert!(listed.contains("table1: 0 result(s) to stamp"), "{listed}");
}
