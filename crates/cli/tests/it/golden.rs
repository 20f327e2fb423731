//! `safeloop sim --json` on the stored scenarios of `tests/golden/` prints what the simulator
//! printed before it ran the daemons' state machines (see `tests/golden/README.md`).

use std::path::Path;
use std::process::Command;

#[test]
fn golden_summaries_are_unchanged() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| {
            let p = e.ok()?.path();
            if p.extension()? != "args" {
                return None;
            }
            Some(p.file_stem()?.to_string_lossy().into_owned())
        })
        .collect();
    names.sort();
    assert!(names.len() >= 7, "{names:?}");
    let mut wrong = Vec::new();
    for name in &names {
        let args = std::fs::read_to_string(dir.join(format!("{name}.args"))).unwrap();
        let want = std::fs::read_to_string(dir.join(format!("{name}.json"))).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_safeloop"))
            .arg("sim")
            .args(args.split_whitespace())
            .arg("--json")
            .current_dir(&repo)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let got = String::from_utf8(out.stdout).unwrap();
        if got != want {
            wrong.push(format!("{name}:\n--- stored\n{want}\n--- now\n{got}"));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}
