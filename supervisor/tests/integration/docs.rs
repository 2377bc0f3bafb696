//! The repository's own documents are what a user who clones it reads: none of its files names
//! a document the repository does not hold, and every local link of the Markdown files
//! resolves.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The repository's text files (what git tracks, or every file outside target/ and .git/).
fn files() -> Vec<PathBuf> {
    let out = std::process::Command::new("git")
        .args(["ls-files", "--cached", "--others", "--exclude-standard"])
        .current_dir(root())
        .output();
    match out {
        Ok(out) if out.status.success() => String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| root().join(l))
            .collect(),
        _ => {
            let mut all = Vec::new();
            let mut dirs = vec![root()];
            while let Some(d) = dirs.pop() {
                for e in std::fs::read_dir(&d).unwrap().flatten() {
                    let p = e.path();
                    let name = e.file_name();
                    if name == "target" || name == ".git" {
                        continue;
                    }
                    if p.is_dir() {
                        dirs.push(p);
                    } else {
                        all.push(p);
                    }
                }
            }
            all
        }
    }
}

#[test]
fn no_file_names_a_document_outside_the_repository() {
    // The team's working notes, which a clone does not have (spelt in pieces so that this
    // file does not name them).
    let outside = [
        ["SCIENCE", ".md"].concat(),
        ["PAPER", ".md"].concat(),
        ["DESIGN", ".md"].concat(),
        ["STYLE", ".md"].concat(),
        ["../", "shared"].concat(),
    ];
    let mut found = Vec::new();
    for file in files() {
        let Ok(text) = std::fs::read_to_string(&file) else {
            continue;
        };
        for (n, line) in text.lines().enumerate() {
            if outside.iter().any(|o| line.contains(o.as_str())) {
                found.push(format!("{}:{}: {line}", file.display(), n + 1));
            }
        }
    }
    assert!(found.is_empty(), "{}", found.join("\n"));
}

#[test]
fn every_local_link_of_the_markdown_files_resolves() {
    let mut broken = Vec::new();
    for file in files()
        .into_iter()
        .filter(|f| f.extension().is_some_and(|e| e == "md"))
    {
        let text = std::fs::read_to_string(&file).unwrap();
        let dir = file.parent().unwrap();
        // [text](target) with a relative target, its #anchor dropped.
        for piece in text.split("](").skip(1) {
            let Some(target) = piece.split(')').next() else {
                continue;
            };
            let target = target.split('#').next().unwrap_or_default().trim();
            if target.is_empty() || target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            if !dir.join(target).exists() {
                broken.push(format!("{}: {target}", file.display()));
            }
        }
    }
    assert!(broken.is_empty(), "{}", broken.join("\n"));
}

/// A second implementation of the protocol, in Python from docs/protocol.md alone, decodes
/// every golden example of the document to its JSON view and encodes it back byte for byte.
#[test]
fn the_python_codec_reads_every_example_of_the_protocol_document() {
    let out = std::process::Command::new("python3")
        .arg(root().join("examples/python/check_protocol_doc.py"))
        .arg(root().join("docs/protocol.md"))
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("18 messages"));
}
