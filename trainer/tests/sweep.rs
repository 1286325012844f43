//! `trainer sweep`: N shards run one after the other write the same files as the unsharded
//! run (timings and the command line aside), each shard only its own pieces, and `--merge`
//! refuses an incomplete sweep.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

const SWEEP: [&str; 16] = [
    "sweep",
    "--algos",
    "sac,td3,a2c",
    "--region",
    "NSW",
    "--dist",
    "uniform",
    "--seeds",
    "1..2",
    "--steps",
    "700",
    "--eval-every",
    "350",
    "--validation-days",
    "2",
    "--keep-last",
];

fn trainer(out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(SWEEP)
        .arg("--out")
        .arg(out)
        .args(extra)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bess-sweep-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Every file under `dir`, relative to it.
fn files(dir: &Path) -> BTreeSet<PathBuf> {
    let mut out = BTreeSet::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                out.insert(path.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out
}

/// A file's content with what differs from run to run taken out: the manifests' command and
/// timings, the curves' steps-per-second column.
fn comparable(path: &Path) -> Vec<u8> {
    let bytes = std::fs::read(path).unwrap();
    let name = path.to_string_lossy();
    if name.ends_with(".json") && !name.ends_with("sweep.json") {
        let mut m: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        let training = m["training"].as_object_mut().unwrap();
        for key in ["command", "wall_time_s", "steps_per_second"] {
            training.remove(key).unwrap();
        }
        return serde_json::to_vec(&m).unwrap();
    }
    if name.ends_with("sweep.json") {
        let mut rows: Vec<serde_json::Value> = serde_json::from_slice(&bytes).unwrap();
        for row in &mut rows {
            let row = row.as_object_mut().unwrap();
            row.remove("wall_time_s").unwrap();
            row.remove("steps_per_second").unwrap();
        }
        return serde_json::to_vec(&rows).unwrap();
    }
    if name.ends_with(".curve.csv") {
        let text = String::from_utf8(bytes).unwrap();
        let kept: Vec<String> = text
            .lines()
            .map(|l| l.rsplit_once(',').unwrap().0.to_string())
            .collect();
        return kept.join("\n").into_bytes();
    }
    bytes
}

/// The pieces (`<algorithm>/seed<k>`) that have files under `dir`.
fn pieces(dir: &Path) -> BTreeSet<PathBuf> {
    files(dir)
        .into_iter()
        .filter_map(|f| f.parent().map(Path::to_path_buf))
        .filter(|p| !p.as_os_str().is_empty())
        .collect()
}

#[test]
fn shards_run_one_after_another_write_the_unsharded_files() {
    let whole = scratch("whole");
    let out = trainer(&whole, &[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(trainer(&whole, &["--merge"]).status.success());

    let sharded = scratch("sharded");
    let (n, mut seen) = (4, BTreeSet::new());
    for i in 0..n {
        // Before the last shard the sweep is incomplete, and merge says so.
        let merge = trainer(&sharded, &["--merge"]);
        assert!(!merge.status.success());
        assert!(String::from_utf8_lossy(&merge.stderr).contains("incomplete"));
        let out = trainer(&sharded, &["--shard", &format!("{i}/{n}")]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let now = pieces(&sharded.join("comparison"));
        let new: BTreeSet<_> = now.difference(&seen).cloned().collect();
        // Six pieces round-robin over four shards: 2, 2, 1, 1, none written twice.
        assert_eq!(new.len(), if i < 2 { 2 } else { 1 }, "shard {i}: {new:?}");
        seen = now;
    }
    assert!(trainer(&sharded, &["--merge"]).status.success());

    assert_same_files(&whole.join("comparison"), &sharded.join("comparison"));

    // The shipped Slurm script (which the Kubernetes Job runs too), as three array tasks and
    // the merge job, with this sweep's arguments.
    let slurm = scratch("slurm");
    std::fs::create_dir_all(&slurm).unwrap();
    let args_file = slurm.join("sweep.args");
    std::fs::write(&args_file, SWEEP[1..].join(" ")).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/cluster/sweep.slurm");
    let task = |vars: &[(&str, String)]| {
        let out = Command::new("bash")
            .arg(&script)
            .env("TRAINER", env!("CARGO_BIN_EXE_trainer"))
            .env("SWEEP_ARGS_FILE", &args_file)
            .env("OUT", slurm.join("out"))
            .envs(vars.iter().map(|(k, v)| (*k, v.as_str())))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    for i in 0..3 {
        task(&[
            ("SLURM_ARRAY_TASK_ID", i.to_string()),
            ("SHARDS", "3".into()),
        ]);
    }
    task(&[("MERGE", "1".into())]);
    assert_same_files(&whole.join("comparison"), &slurm.join("out/comparison"));
    for dir in [whole, sharded, slurm] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

fn assert_same_files(a: &Path, b: &Path) {
    assert_eq!(files(a), files(b));
    assert_eq!(files(a).len(), 6 * 3 + 1);
    for file in files(a) {
        assert_eq!(
            comparable(&a.join(&file)),
            comparable(&b.join(&file)),
            "{}",
            file.display()
        );
    }
}
