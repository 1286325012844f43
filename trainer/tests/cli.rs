//! The `trainer` binary end to end: exporting and re-scoring a day, rebuilding `data/` from the
//! raw AEMO rows, and clear errors for bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn trainer(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(args)
        .output()
        .expect("trainer runs")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bess-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn exported_day_is_scored_like_the_sampled_one() {
    let dir = temp_dir("export");
    let day = dir.join("day.csv");
    let out = trainer(&[
        "scenario",
        "--region",
        "SA",
        "--dist",
        "beta",
        "--seed",
        "7",
        "--out",
        day.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = std::fs::read_to_string(&day).unwrap();
    assert!(text.starts_with("interval,demand_kw,pv_kw,tariff,battery_cost\n"));
    assert_eq!(text.lines().count(), 49);

    let json = dir.join("eval.json");
    let out = trainer(&[
        "evaluate",
        "--day",
        day.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    for solver in ["optimum", "day-ahead", "price-rule", "grid-only"] {
        assert!(stdout.contains(solver), "{stdout}");
    }
    assert!(stdout.contains("/ given (envelope 0), 1 day\n"), "{stdout}");
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let solvers = doc["reports"][0]["solvers"].as_array().unwrap();
    let optimum = solvers[0]["summary"]["mean"]["cost"].as_f64().unwrap();
    for s in solvers {
        assert!(
            s["summary"]["mean"]["adjusted_cost"].as_f64().unwrap() >= optimum - 1e-6,
            "{s}"
        );
    }
    // The day given as realised has no separate forecast: day-ahead is the optimum itself.
    let day_ahead = solvers[1]["summary"]["mean"]["cost"].as_f64().unwrap();
    assert!((day_ahead - optimum).abs() < 1e-6 * optimum.abs());
}

#[test]
fn evaluate_writes_csv_for_several_pairs() {
    let dir = temp_dir("pairs");
    let csv = dir.join("eval.csv");
    let no_policies = dir.join("no-policies");
    std::fs::create_dir_all(&no_policies).unwrap();
    let args = [
        "evaluate",
        "--region",
        "TAS,VIC",
        "--dist",
        "normal,lognormal",
        "--days",
        "3",
        "--csv",
        csv.to_str().unwrap(),
    ];
    let out = trainer(&[&args[..], &["--policies", no_policies.to_str().unwrap()]].concat());
    assert!(out.status.success(), "{}", stderr(&out));
    let text = std::fs::read_to_string(&csv).unwrap();
    // Header + 2 regions × 2 distributions × 5 solvers (no policies: no SAC).
    assert_eq!(text.lines().count(), 1 + 20, "{text}");
    assert!(
        text.lines()
            .nth(1)
            .unwrap()
            .starts_with("TAS,normal,0.1,3,optimum,1,"),
        "{text}"
    );

    // With the shipped policies, SAC is scored too, where a policy exists for the pair.
    let out = trainer(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = std::fs::read_to_string(&csv).unwrap();
    let shipped = ["TAS_normal", "TAS_lognormal", "VIC_normal", "VIC_lognormal"]
        .iter()
        .filter(|stem| {
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join(format!("../policies/{stem}.json"))
                .exists()
        })
        .count();
    assert_eq!(
        text.lines()
            .filter(|l| l.split(',').nth(4) == Some("sac"))
            .count(),
        shipped,
        "{text}"
    );
}

#[test]
fn bad_input_is_a_clear_error() {
    let dir = temp_dir("bad");
    let day = dir.join("bad.csv");
    std::fs::write(
        &day,
        "interval,demand_kw,pv_kw,tariff,battery_cost\n0,100,0,0.1,0.02\n1,oops,0,0.1,0.02\n",
    )
    .unwrap();
    let out = trainer(&["evaluate", "--day", day.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("bad.csv, line 3"), "{}", stderr(&out));

    let out = trainer(&["evaluate", "--region", "WA"]);
    assert!(
        !out.status.success() && stderr(&out).contains("--region `WA`"),
        "{}",
        stderr(&out)
    );

    let out = trainer(&["evaluate", "--dist", "cauchy"]);
    assert!(
        !out.status.success() && stderr(&out).contains("--dist `cauchy`"),
        "{}",
        stderr(&out)
    );

    // No days to score is refused by flag, not printed as an empty table.
    for args in [
        &["evaluate", "--days", "0"][..],
        &["evaluate", "--dates", "2023-05", "--draws", "0"],
        &["report", "--days", "0"],
    ] {
        let out = trainer(args);
        let flag = args[args.len() - 2];
        assert!(
            !out.status.success()
                && stderr(&out).contains(&format!("invalid value '0' for '{flag}")),
            "{args:?}: {}",
            stderr(&out)
        );
    }

    let out = trainer(&[
        "scenario",
        "--region",
        "SA",
        "--seed",
        "1",
        "--envelope",
        "NaN",
    ]);
    assert!(
        !out.status.success() && stderr(&out).contains("envelope"),
        "{}",
        stderr(&out)
    );

    let system = dir.join("system.json");
    std::fs::write(&system, r#"{"capacity_kwh": 0}"#).unwrap();
    let out = trainer(&[
        "evaluate",
        "--days",
        "1",
        "--system",
        system.to_str().unwrap(),
    ]);
    assert!(
        !out.status.success() && stderr(&out).contains("capacity_kwh"),
        "{}",
        stderr(&out)
    );

    std::fs::write(&system, r#"{"capacity": 5}"#).unwrap();
    let out = trainer(&[
        "evaluate",
        "--days",
        "1",
        "--system",
        system.to_str().unwrap(),
    ]);
    assert!(
        !out.status.success() && stderr(&out).contains("unknown field `capacity`"),
        "{}",
        stderr(&out)
    );

    for (flag, value, says) in [
        (
            "--tariff-family-weight",
            "negative",
            "expected FAMILY=WEIGHT",
        ),
        (
            "--tariff-family-weight",
            "storm=2",
            "unknown family `storm`",
        ),
        ("--tariff-family-weight", "spike=-1", "must be ≥ 0"),
        (
            "--real-tariff-share",
            "1.5",
            "--real-tariff-share must be within",
        ),
        ("--late-spike-share", "1.5", "--late-spike-share: "),
    ] {
        let out = trainer(&[
            "train-sac",
            "--calendar",
            "2022-01",
            "--steps",
            "10",
            flag,
            value,
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert!(
            !out.status.success() && stderr(&out).contains(says),
            "{flag} {value}: {}",
            stderr(&out)
        );
    }

    // The price curve is part of the forecast observation; without it the flag is refused.
    let out_dir = dir.to_str().unwrap();
    let out = trainer(&["train-sac", "--forecast-price-curve", "--out", out_dir]);
    assert!(
        !out.status.success() && stderr(&out).contains("forecast_price_curve"),
        "{}",
        stderr(&out)
    );

    // The calendar's own flags are refused without --calendar rather than silently ignored.
    for args in [
        &["--real-tariff-share", "0.6"][..],
        &["--tariff-family-weight", "negative=6"],
        &["--late-spike-share", "0.5"],
        &["--pool-regions"],
        &["--validation-dates", "validation"],
        &["--validation-tariff-families"],
    ] {
        let out_dir = dir.to_str().unwrap();
        let out = trainer(&[&["train-sac", "--steps", "10", "--out", out_dir], args].concat());
        assert!(
            !out.status.success() && stderr(&out).contains("--calendar"),
            "{args:?}: {}",
            stderr(&out)
        );
    }

    // Counts that cannot be zero and margins past the SOC range are refused by name (a zero
    // --eval-every used to validate after every step; --steps 0 wrote an untrained policy).
    for (flag, value, says) in [
        ("--steps", "0", "--steps"),
        ("--eval-every", "0", "--eval-every"),
        ("--validation-days", "0", "--validation-days"),
        ("--soc-window-margin", "0.9", "reward.soc_window_margin"),
        ("--end-target-margin", "2", "reward.end_target_margin"),
    ] {
        let out_dir = dir.to_str().unwrap();
        let out = trainer(&["train-sac", flag, value, "--out", out_dir]);
        assert!(
            !out.status.success() && stderr(&out).contains(says),
            "{flag} {value}: {}",
            stderr(&out)
        );
    }

    let out = trainer(&["evaluate", "--date", "2031-01-01", "--days", "1"]);
    assert!(
        !out.status.success() && stderr(&out).contains("2031-01-01"),
        "{}",
        stderr(&out)
    );

    // A malformed AEMO file: the error names file and line, and nothing is written.
    let aemo = dir.join("PRICE_AND_DEMAND_202306_SA1.csv");
    std::fs::write(
        &aemo,
        "REGION,SETTLEMENTDATE,TOTALDEMAND,RRP,PERIODTYPE\nSA1,2023/06/13 00:05:00,1200,x,TRADE\n",
    )
    .unwrap();
    let out_dir = dir.join("data");
    let out = trainer(&[
        "import-aemo",
        "--region",
        "SA",
        "--price-demand",
        aemo.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("RRP `x` is not a number (PRICE_AND_DEMAND_202306_SA1.csv:2)"),
        "{}",
        stderr(&out)
    );
    assert!(!out_dir.exists(), "nothing may be written after a bad row");
}

/// Rebuilds the five profiles from `../shared/data/aemo/` and compares them with `data/`
/// byte for byte. Without `../shared` there is nothing to rebuild from: the test says so.
#[test]
fn shipped_profiles_rebuild_from_the_raw_aemo_rows() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let shared = root.join("../shared/data/aemo");
    if !shared.join("price_and_demand_2023-06-13.csv").exists() {
        eprintln!(
            "SKIPPED shipped_profiles_rebuild_from_the_raw_aemo_rows: {} is not present",
            shared.display()
        );
        return;
    }
    let out_dir = temp_dir("rebuild");
    let out = trainer(&["import-aemo", "--out", out_dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    for file in [
        "NSW.csv",
        "QLD.csv",
        "SA.csv",
        "TAS.csv",
        "VIC.csv",
        "profiles.json",
    ] {
        let rebuilt = std::fs::read(out_dir.join("2023-06-13").join(file)).unwrap();
        let shipped = std::fs::read(root.join("data/2023-06-13").join(file)).unwrap();
        assert!(
            rebuilt == shipped,
            "data/2023-06-13/{file} differs from its rebuild; run `trainer import-aemo`"
        );
    }
}

/// Rebuilds the calendar (every month of `../shared/data/aemo/months/`, five regions) and
/// compares it with `data/calendar/` byte for byte; its 13 June 2023 is the shipped paper's day.
#[test]
fn shipped_calendar_rebuilds_from_the_raw_aemo_months() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    if !root.join("../shared/data/aemo/months").is_dir() {
        eprintln!(
            "SKIPPED shipped_calendar_rebuilds_from_the_raw_aemo_months: no ../shared/data/aemo/months"
        );
        return;
    }
    let out_dir = temp_dir("calendar");
    // The scale of a region is fixed by 13 June 2023, which the months hold.
    let out = trainer(&[
        "import-aemo",
        "--calendar",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("SA: 850 days in 28 months, 1 left out"),
        "{stdout}"
    );
    assert!(stdout.contains("SA 2022-05-23: left out: the rooftop PV (MEASUREMENT) interval ending 13:30 is unusable"), "{stdout}");
    let shipped = root.join("data/calendar");
    let mut files = 0;
    for region in ["NSW", "QLD", "SA", "TAS", "VIC"] {
        for entry in std::fs::read_dir(shipped.join(region)).unwrap().flatten() {
            let name = entry.file_name();
            let rebuilt = std::fs::read(out_dir.join("calendar").join(region).join(&name)).unwrap();
            assert!(
                rebuilt == std::fs::read(entry.path()).unwrap(),
                "data/calendar/{region}/{name:?} differs from its rebuild"
            );
            files += 1;
        }
        let paper_day =
            std::fs::read_to_string(root.join(format!("data/2023-06-13/{region}.csv"))).unwrap();
        let month = std::fs::read_to_string(shipped.join(region).join("2023-06.csv")).unwrap();
        let rows: Vec<&str> = month
            .lines()
            .filter_map(|l| l.strip_prefix("2023-06-13,"))
            .collect();
        assert_eq!(
            rows,
            paper_day.lines().skip(1).collect::<Vec<_>>(),
            "{region}: 13 June 2023"
        );
    }
    assert_eq!(files, 140);
    let manifest = |dir: &Path| std::fs::read(dir.join("calendar.json")).unwrap();
    assert!(manifest(&out_dir.join("calendar")) == manifest(&shipped));
}

/// AEMO's files for SA, 1 and 2 June 2024 (after the calendar): demand 1,500 MW, RRP 80 $/MWh
/// at night and −20 from 10:00 to 15:00, PV 400 MW from 09:00 to 16:00.
fn later_aemo_month(dir: &Path) -> (PathBuf, PathBuf) {
    let stamp = |day: u32, minutes: u32| {
        let (day, minutes) = (day + minutes / 1440, minutes % 1440);
        format!(
            "2024/06/{day:02} {:02}:{:02}:00",
            minutes / 60,
            minutes % 60
        )
    };
    let mut price = String::from("REGION,SETTLEMENTDATE,TOTALDEMAND,RRP,PERIODTYPE\n");
    let mut pv = String::from(
        "C,SETP.WORLD,DVD_ROOFTOP_PV_ACTUAL,AEMO,PUBLIC\nI,ROOFTOP,ACTUAL,2,INTERVAL_DATETIME,REGIONID,POWER,QI,TYPE,LASTCHANGED\n",
    );
    for day in 1..=2 {
        for m in (5..=1440).step_by(5) {
            let rrp = if (600..900).contains(&m) { -20 } else { 80 };
            price.push_str(&format!("SA1,{},1500,{rrp},TRADE\n", stamp(day, m)));
        }
        for m in (30..=1440).step_by(30) {
            let power = if (540..960).contains(&m) { 400 } else { 0 };
            pv.push_str(&format!(
                "D,ROOFTOP,ACTUAL,2,\"{}\",SA1,{power},1,MEASUREMENT,\"x\"\n",
                stamp(day, m)
            ));
        }
    }
    pv.push_str("C,\"END OF REPORT\",3\n");
    let paths = (
        dir.join("PRICE_AND_DEMAND_202406_SA1.csv"),
        dir.join("PUBLIC_DVD_ROOFTOP_PV_ACTUAL_202406010000.CSV"),
    );
    std::fs::write(&paths.0, price).unwrap();
    std::fs::write(&paths.1, pv).unwrap();
    paths
}

/// A month after the calendar, added with `import-aemo --calendar --add`, is scored by
/// `evaluate --dates` like any other; a range holding a day the import left out skips it and
/// says so; a month not imported is an error naming the command that imports it.
#[test]
fn a_month_after_the_calendar_is_imported_and_scored() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = temp_dir("later-month");
    let data = dir.join("data");
    // SA's May 2022 of the shipped calendar (it has a day left out); the scale comes from the
    // calendar's manifest, the folder holding no paper's day.
    std::fs::create_dir_all(data.join("calendar/SA")).unwrap();
    let may = "calendar/SA/2022-05.csv";
    std::fs::copy(root.join("data").join(may), data.join(may)).unwrap();
    let shipped = std::fs::read_to_string(root.join("data/calendar/calendar.json")).unwrap();
    let mut manifest: serde_json::Value = serde_json::from_str(&shipped).unwrap();
    let regions = manifest["regions"].as_array_mut().unwrap();
    regions.retain(|r| r["region"] == "SA");
    let may = regions[0]["months"]["2022-05"].clone();
    regions[0]["months"] = serde_json::json!({ "2022-05": may });
    std::fs::write(data.join("calendar/calendar.json"), manifest.to_string()).unwrap();

    let (price, pv) = later_aemo_month(&dir);
    let data_arg = data.to_str().unwrap();
    let import = trainer(&[
        "import-aemo",
        "--calendar",
        "--add",
        "--region",
        "SA",
        "--price-demand",
        price.to_str().unwrap(),
        "--rooftop-pv",
        pv.to_str().unwrap(),
        "--out",
        data_arg,
    ]);
    assert!(import.status.success(), "{}", stderr(&import));
    assert!(String::from_utf8_lossy(&import.stdout).contains("SA: 2 days in 1 months, 0 left out"));
    let evaluate = |dates: &str| {
        trainer(&[
            "evaluate", "--data", data_arg, "--dates", dates, "--region", "SA", "--dist", "none",
        ])
    };
    let out = evaluate("2024-06-01..2024-06-02");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout.contains("2 days (2024-06-01 to 2024-06-02"),
        "{stdout}"
    );
    assert!(
        stdout.contains("\nsac "),
        "SAC acts on a day outside the split: {stdout}"
    );

    let out = evaluate("2022-05-22..2022-05-24");
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("SA 2022-05-23: left out at import"),
        "{}",
        stderr(&out)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("2 days (2022-05-22 to 2022-05-24"));

    let out = evaluate("2024-07");
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("2024-07-01 is outside the calendar"),
        "{}",
        stderr(&out)
    );
    assert!(
        stderr(&out).contains("import-aemo --calendar --add"),
        "{}",
        stderr(&out)
    );
}

/// `data/battery_value.json` is what `trainer battery-value` writes from the shipped calendar,
/// byte for byte, and its values are the grid-only cost less the optimum's.
#[test]
fn shipped_battery_values_are_reproduced_by_their_command() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = temp_dir("battery-value");
    std::os::unix::fs::symlink(root.join("data/calendar"), dir.join("calendar")).unwrap();
    let out = trainer(&["battery-value", "--data", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let rebuilt = std::fs::read_to_string(dir.join("battery_value.json")).unwrap();
    let shipped = std::fs::read_to_string(root.join("data/battery_value.json")).unwrap();
    assert!(
        rebuilt == shipped,
        "data/battery_value.json differs from its rebuild"
    );
    let file: serde_json::Value = serde_json::from_str(&shipped).unwrap();
    let sa = file["regions"]["SA"].as_array().unwrap();
    assert_eq!(sa.len(), 851, "one value a day, 2022-01-01 to 2024-04-30");
    assert!(sa[142].is_null(), "2022-05-23 was left out at import");
    assert!(
        sa.iter().flat_map(|v| v.as_f64()).all(|v| v >= -1e-9),
        "a battery never costs money with perfect foresight"
    );
}

/// `train-sac` on NSW's January 2022 with mixed noise and the forecast observation, checkpoints
/// kept on two weeks of January 2023: the calendar runs of these tests (their own flags follow).
const CALENDAR_MONTH_NSW: &[&str] = &[
    "train-sac",
    "--region",
    "NSW",
    "--dist",
    "mixed",
    "--calendar",
    "2022-01",
    "--validation-dates",
    "2023-01-07..2023-01-21",
    "--obs-mode",
    "forecast",
];

/// `train-sac --calendar`: one policy on a month of days with mixed noise and generated
/// tariffs, the forecast observation in its manifest, and `evaluate` acting with it for a
/// distribution it was not named after (the lookup's `<REGION>_mixed`).
#[test]
fn a_calendar_policy_is_trained_recorded_and_found() {
    let dir = temp_dir("calendar-policy");
    let out = trainer(
        &[
            CALENDAR_MONTH_NSW,
            &[
                "--real-tariff-share",
                "0.5",
                "--tariff-family-weight",
                "negative=3",
                "--late-spike-share",
                "0.5",
                "--per-day-reward-scale",
                "--steps",
                "1200",
                "--eval-every",
                "600",
                "--validation-days",
                "3",
                "--out",
                dir.to_str().unwrap(),
            ],
        ]
        .concat(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("NSW_mixed.json")).unwrap())
            .unwrap();
    assert_eq!(manifest["distribution"], "mixed");
    assert_eq!(manifest["env"]["obs_mode"], "forecast");
    assert_eq!(manifest["network"]["obs_len"], 49);
    assert_eq!(manifest["env"]["reward"]["per_day_scale"], true);
    let days = manifest["training"]["training_days"].as_str().unwrap();
    assert!(
        days.starts_with("31 forecast days of NSW (2022-01)"),
        "{days}"
    );
    assert!(days.contains("6 noise models"), "{days}");
    assert!(
        days.contains(
            "(family weights flat 1, two-level 1, three-level 1, spike 1, negative 3, scaled 1) \
             (share 0.5 of the spikes ending at midnight)"
        ),
        "{days}"
    );
    let eval = trainer(&[
        "evaluate",
        "--region",
        "NSW",
        "--dist",
        "beta",
        "--date",
        "2024-02-02",
        "--days",
        "2",
        "--policies",
        dir.to_str().unwrap(),
    ]);
    assert!(eval.status.success(), "{}", stderr(&eval));
    let table = String::from_utf8_lossy(&eval.stdout);
    assert!(table.lines().any(|l| l.starts_with("sac ")), "{table}");
}

#[test]
fn every_tariff_family_is_scored_and_tabled() {
    let dir = temp_dir("families");
    let json = dir.join("families.json");
    let out = trainer(&[
        "evaluate",
        "--region",
        "TAS",
        "--dates",
        "2022-03-01..2022-03-02",
        "--tariff-family",
        "all",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let reports = file["reports"].as_array().unwrap();
    let families: Vec<&str> = reports
        .iter()
        .map(|r| r["tariff_family"].as_str().unwrap())
        .collect();
    assert_eq!(
        families,
        [
            "real",
            "flat",
            "two-level",
            "three-level",
            "spike",
            "negative",
            "scaled"
        ]
    );
    // The table's last cell is the mean over the families of each solver's mean gap.
    let mean_gap = |solver: &str| {
        reports
            .iter()
            .map(|r| {
                let s = r["solvers"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|s| s["solver"] == solver)
                    .unwrap();
                s["summary"]["mean"]["gap_pct"].as_f64().unwrap()
            })
            .sum::<f64>()
            / reports.len() as f64
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    let row = stdout
        .lines()
        .skip_while(|l| !l.starts_with("mean gap % by tariff family"))
        .find(|l| l.starts_with("TAS uniform"))
        .unwrap_or_else(|| panic!("no family table in {stdout}"));
    let last: Vec<f64> = row
        .rsplit("   ")
        .next()
        .unwrap()
        .split(" / ")
        .map(|x| x.trim().parse().unwrap())
        .collect();
    let expected = [mean_gap("sac"), mean_gap("price-rule"), mean_gap("mpc")];
    for (got, want) in last.iter().zip(expected) {
        assert!(
            (got - want).abs() < 0.006,
            "{row}: {last:?} against {expected:?}"
        );
    }
    assert!(
        expected[1] > expected[2],
        "the price rule trails MPC: {expected:?}"
    );
}

/// A CSV file's header and rows, split at commas (the trainer's files quote nothing).
fn csv_table(text: &str) -> (Vec<&str>, Vec<Vec<&str>>) {
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').collect();
    (header, lines.map(|l| l.split(',').collect()).collect())
}

/// `--days-csv` names every day, draw and solver, and its rows are the days the summaries are
/// of: their mean and worst gap are the JSON's; `--intervals-csv`'s rows add up to them.
#[test]
fn day_rows_name_the_days_behind_the_summaries() {
    let dir = temp_dir("day-rows");
    let (json, days) = (dir.join("spike.json"), dir.join("days.csv"));
    let intervals = dir.join("intervals.csv");
    let out = trainer(&[
        "evaluate",
        "--region",
        "SA",
        "--dates",
        "2023-08-05..2023-08-07",
        "--tariff-family",
        "spike",
        "--json",
        json.to_str().unwrap(),
        "--days-csv",
        days.to_str().unwrap(),
        "--intervals-csv",
        intervals.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let solvers = file["reports"][0]["solvers"].as_array().unwrap();
    let csv = std::fs::read_to_string(&days).unwrap();
    let (header, rows) = csv_table(&csv);
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    assert_eq!(rows.len(), 3 * solvers.len(), "{csv}");
    for solver in solvers {
        let name = solver["solver"].as_str().unwrap();
        let gaps: Vec<f64> = rows
            .iter()
            .filter(|r| r[column("solver")] == name)
            .map(|r| r[column("gap_pct")].parse().unwrap())
            .collect();
        let dates: Vec<&str> = rows
            .iter()
            .filter(|r| r[column("solver")] == name)
            .map(|r| r[column("date")])
            .collect();
        assert_eq!(dates, ["2023-08-05", "2023-08-06", "2023-08-07"]);
        let mean = gaps.iter().sum::<f64>() / 3.0;
        let worst = gaps.iter().copied().fold(f64::MIN, f64::max);
        let summary = &solver["summary"];
        assert!(
            (mean - summary["mean"]["gap_pct"].as_f64().unwrap()).abs() < 1e-9,
            "{name}"
        );
        assert!(
            (worst - summary["worst"]["gap_pct"].as_f64().unwrap()).abs() < 1e-9,
            "{name}"
        );
    }
    assert!(rows.iter().all(|r| r[column("tariff_family")] == "spike"
        && r[column("region")] == "SA"
        && r[column("seed")] == "1000000"));

    // Each day row's cost is the sum of its intervals' costs, 48 of them.
    let interval_csv = std::fs::read_to_string(&intervals).unwrap();
    let (interval_header, steps) = csv_table(&interval_csv);
    let at = |name: &str| interval_header.iter().position(|h| *h == name).unwrap();
    assert_eq!(steps.len(), 48 * rows.len());
    for row in &rows {
        let of_day: Vec<&Vec<&str>> = steps
            .iter()
            .filter(|s| {
                s[at("date")] == row[column("date")] && s[at("solver")] == row[column("solver")]
            })
            .collect();
        assert_eq!(of_day.len(), 48);
        let sum: f64 = of_day
            .iter()
            .map(|s| s[at("cost")].parse::<f64>().unwrap())
            .sum();
        let cost: f64 = row[column("cost")].parse().unwrap();
        assert!(
            (sum - cost).abs() < 1e-6 * cost.abs().max(1.0),
            "{sum} against {cost}"
        );
    }

    let out = trainer(&["evaluate", "--days-csv", days.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("--days-csv and --intervals-csv need --dates"),
        "{}",
        stderr(&out)
    );
}

/// `trainer ensemble` scores the ensemble as it acts on its first member's validation days,
/// rebuilt from that member's recorded command: an ensemble of one member twice acts as that
/// member, so its figures must be the member's own record to the bit; a member whose command
/// cannot be read again is refused naming its file.
#[test]
fn an_ensemble_is_scored_on_its_first_members_validation_days() {
    let dir = temp_dir("ensemble-validation");
    for seed in ["1", "2"] {
        let out = trainer(
            &[
                CALENDAR_MONTH_NSW,
                &[
                    "--steps",
                    "700",
                    "--eval-every",
                    "350",
                    "--validation-days",
                    "4",
                    "--seed",
                    seed,
                    "--out",
                    dir.join(format!("seed{seed}")).to_str().unwrap(),
                ],
            ]
            .concat(),
        );
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let stem = |seed: &str| dir.join(format!("seed{seed}/NSW_mixed"));
    let read = |path: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    };
    let ensemble = |members: &[PathBuf], out: &Path, flags: &[&str]| {
        let mut args: Vec<String> = ["ensemble"]
            .iter()
            .chain(flags)
            .map(|f| f.to_string())
            .collect();
        for m in members {
            args.extend(["--member".into(), m.display().to_string()]);
        }
        args.extend(["--out".into(), out.display().to_string()]);
        trainer(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let twice = dir.join("twice/NSW_mixed");
    let out = ensemble(&[stem("1"), stem("1")], &twice, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let (member, doubled) = (
        read(&stem("1").with_extension("json")),
        read(&twice.with_extension("json")),
    );
    let scored = &doubled["ensemble_evaluation"];
    for field in [
        "mean_cost",
        "mean_gap_pct",
        "share_meeting_end_target",
        "validation_days",
    ] {
        assert_eq!(scored[field], member["evaluation"][field], "{field}");
    }
    let pair = dir.join("pair/NSW_mixed");
    let out = ensemble(&[stem("1"), stem("2")], &pair, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let both = read(&pair.with_extension("json"));
    assert_eq!(both["ensemble_evaluation"]["validation_days"], 4);
    assert_eq!(
        both["evaluation"], member["evaluation"],
        "the first member's record stays"
    );
    // A first member whose command is not a training command is refused by name.
    let mut hand_made = member.clone();
    hand_made["training"]["command"] = "made by hand".into();
    let copy = dir.join("hand/NSW_mixed");
    std::fs::create_dir_all(copy.parent().unwrap()).unwrap();
    std::fs::write(copy.with_extension("json"), hand_made.to_string()).unwrap();
    std::fs::copy(
        stem("1").with_extension("safetensors"),
        copy.with_extension("safetensors"),
    )
    .unwrap();
    let out = ensemble(
        &[copy.clone(), stem("2")],
        &dir.join("refused/NSW_mixed"),
        &[],
    );
    assert!(!out.status.success());
    let message = stderr(&out);
    assert!(
        message.contains("hand/NSW_mixed.json") && message.contains("made by hand"),
        "{message}"
    );
    assert!(
        !dir.join("refused/NSW_mixed.json").exists(),
        "nothing is written when refused"
    );
    assert!(message.contains("--unscored"), "{message}");
    // With --unscored it is written, without figures of its own.
    let unscored = dir.join("unscored/NSW_mixed");
    let out = ensemble(&[copy, stem("2")], &unscored, &["--unscored"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let written = read(&unscored.with_extension("json"));
    assert!(
        written.get("ensemble_evaluation").is_none(),
        "--unscored writes no figures"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `train-sac --init-from`: a fine-tune starts from the named policy's weights (a run shorter
/// than the warm-up never updates, so it keeps them to the bit), records its command, and a
/// policy of another network or observation is refused naming the field.
#[test]
fn a_fine_tune_starts_from_the_policy_it_names() {
    let dir = temp_dir("init-from");
    let train = |extra: &[&str], out: &str| {
        let out_dir = dir.join(out);
        let args = [
            &[
                "train-sac",
                "--steps",
                "300",
                "--eval-every",
                "100",
                "--validation-days",
                "2",
            ],
            extra,
            &["--out", out_dir.to_str().unwrap()],
        ]
        .concat();
        trainer(&args)
    };
    let out = train(&["--hidden", "16,16"], "base");
    assert!(out.status.success(), "{}", stderr(&out));
    let base = dir.join("base/NSW_uniform");
    let base_arg = base.to_str().unwrap();
    let out = train(
        &["--hidden", "16,16", "--seed", "9", "--init-from", base_arg],
        "tuned",
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let tensors = |stem: &Path| {
        let bytes = std::fs::read(stem.with_extension("safetensors")).unwrap();
        let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut named: Vec<(String, Vec<u8>)> = file
            .tensors()
            .into_iter()
            .map(|(name, view)| (name, view.data().to_vec()))
            .collect();
        named.sort();
        named
    };
    let tuned = dir.join("tuned/NSW_uniform");
    assert_eq!(
        tensors(&tuned),
        tensors(&base),
        "300 steps < the 500-step warm-up"
    );
    let manifest = std::fs::read_to_string(tuned.with_extension("json")).unwrap();
    assert!(
        manifest.contains(&format!("--init-from {base_arg}")),
        "{manifest}"
    );
    let out = train(&["--hidden", "32,32", "--init-from", base_arg], "wider");
    assert!(!out.status.success());
    let message = stderr(&out);
    assert!(
        message.contains("base/NSW_uniform.json") && message.contains("network.hidden"),
        "{message}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `evaluate` says on how many days the shipped ensemble's late-spike members acted (their gate
/// reads each day's forecast, so every draw of a date counts), in its table and its JSON: on
/// none of these real days, and on every one once a spike fills the last two hours.
#[test]
fn evaluate_says_on_how_many_days_the_late_spike_members_acted() {
    let dir = temp_dir("late-spike-days");
    let late_spike = ["44=13.5", "45=13.5", "46=13.5", "47=13.5"];
    for (edits, acted) in [(&late_spike[..0], 0), (&late_spike[..], 4)] {
        let json = dir.join(format!("{acted}.json"));
        let mut args = vec!["evaluate", "--region", "VIC", "--dist", "none"];
        args.extend(["--dates", "2023-05-20..2023-05-21", "--draws", "2"]);
        args.extend(["--json", json.to_str().unwrap()]);
        for edit in edits {
            args.extend(["--set-tariff", edit]);
        }
        let out = trainer(&args);
        assert!(out.status.success(), "{}", stderr(&out));
        let file: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let late = &file["reports"][0]["late_spike"];
        assert_eq!(late["days"], acted, "{late}");
        assert_eq!(late["actors"], 6, "{late}");
        assert_eq!(late["gate"]["last_hours"], 2.0, "{late}");
        let stdout = String::from_utf8_lossy(&out.stdout);
        let said = format!(
            "late-spike members (actors 4 to 6 of the ensemble) acted on {acted} of 4 days"
        );
        assert!(stdout.contains(&said), "{stdout}");
    }
}

/// `scripts/paired-days.py` pairs two `evaluate --days-csv` files day by day: a file against
/// itself differs by nothing in every family and pooled, and files of other days are refused
/// by name.
#[test]
fn paired_days_pairs_the_same_days_and_refuses_others() {
    let dir = temp_dir("paired-days");
    let days_csv = |range: &str| {
        let path = dir.join(format!("{range}.csv"));
        let out = trainer(&[
            "evaluate",
            "--region",
            "VIC",
            "--dist",
            "none",
            "--dates",
            range,
            "--tariff-family",
            "negative",
            "--days-csv",
            path.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        path
    };
    let (a, b) = (
        days_csv("2023-05-20..2023-05-21"),
        days_csv("2023-05-22..2023-05-23"),
    );
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/paired-days.py");
    let paired = |x: &Path, y: &Path| {
        Command::new("python3")
            .args([script.as_os_str(), x.as_os_str(), y.as_os_str()])
            .output()
            .expect("python3 runs")
    };
    let out = paired(&a, &a);
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    for family in ["negative", "all families"] {
        let row = stdout.lines().find(|l| l.starts_with(family));
        let row = row.unwrap_or_else(|| panic!("{stdout}"));
        let cells = row.split_whitespace().collect::<Vec<_>>().join(" ");
        // B less A, in $/day and in points, each with its interval.
        assert!(
            cells.ends_with(" 0.0 [0.0, 0.0] 0.000 [0.000, 0.000]"),
            "{row}"
        );
    }
    let out = paired(&a, &b);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("do not hold the same days"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn a_shipped_13_june_policy_retrains_to_its_bytes_from_its_recorded_command() {
    // "Weights in the repo are reproducible from the commands written beside them": run one
    // shipped policy's recorded command (its manifest's `training.command`, only `--out`
    // changed) at this commit and compare the weights byte for byte. A change to the training
    // stream (the days drawn, the agent's noise, the update's rounding) breaks it, as the
    // environment's own stream once did unnoticed (policies/EXPERIMENTS.md, "The 13 June
    // policies retrained at the current commit"). A one-pair command, about a minute.
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let shipped = repo.join("policies/seeds/seed2/NSW_uniform");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shipped.with_extension("json")).unwrap())
            .unwrap();
    let command = manifest["training"]["command"].as_str().unwrap();
    let dir = temp_dir("retrain");
    let mut args: Vec<&str> = command.split_whitespace().skip(1).collect();
    let out_flag = args.iter().position(|a| *a == "--out").unwrap();
    args[out_flag + 1] = dir.to_str().unwrap();
    assert!(!args.contains(&"all"), "a one-pair command: {command}");
    let out = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .current_dir(&repo)
        .args(&args)
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", stderr(&out));
    let weights = |base: &Path| std::fs::read(base.with_extension("safetensors")).unwrap();
    assert!(
        weights(&dir.join("NSW_uniform")) == weights(&shipped),
        "`{command}` at this commit gives other weights than {}: retrain the policies whose \
         recorded commands changed meaning, or restore the stream",
        shipped.display()
    );
}
