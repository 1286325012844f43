//! The calendar of SPEC §1b: every AEMO day from January 2022 to April 2024, the fixed
//! train / validation / test split, and the region-month file the days are shipped in.
//!
//! A region-month file (`data/calendar/<REGION>/<YYYY-MM>.csv`) is the day CSV with a `date`
//! column in front: `date,interval,demand_kw,pv_kw,tariff,battery_cost`, 48 rows a day, days in
//! order. A day missing from the month (AEMO's files lacked or duplicated an interval) is simply
//! absent; the data manifest says why.

use crate::scenario::{DAY_CSV_HEADER, Day, ScenarioError};
use jiff::civil::Date;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use thiserror::Error;

/// The first and last day of the calendar (SPEC §1b).
pub const FIRST_DAY: Date = jiff::civil::date(2022, 1, 1);
pub const LAST_DAY: Date = jiff::civil::date(2024, 4, 30);
/// The paper's day: a validation day, and the page's default.
pub const PAPER_DAY: Date = jiff::civil::date(2023, 6, 13);
/// The test months: 2024-01-01 to the end of the calendar.
pub const TEST_FROM: Date = jiff::civil::date(2024, 1, 1);

/// Which part of the fixed split a day belongs to (SPEC §1b).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Split {
    /// 2022-01-01 to 2023-12-31, except the validation days.
    Train,
    /// Every 7th day of 2023 (2023-01-07, 2023-01-14, ...) and 13 June 2023: the only days that
    /// choose checkpoints, settings or recipes.
    Validation,
    /// 2024-01-01 to 2024-04-30: scored for the report only, never to choose anything.
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Validation, Split::Test];

    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Validation => "validation",
            Split::Test => "test",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The split of `date`, or `None` outside the calendar.
    pub fn of(date: Date) -> Option<Self> {
        if !in_calendar(date) {
            return None;
        }
        if date >= TEST_FROM {
            return Some(Split::Test);
        }
        let every_seventh = date.year() == 2023 && date.day_of_year() % 7 == 0;
        if every_seventh || date == PAPER_DAY {
            Some(Split::Validation)
        } else {
            Some(Split::Train)
        }
    }

    /// Every day of the calendar in this split, in order.
    pub fn days(self) -> Vec<Date> {
        days_between(FIRST_DAY, LAST_DAY)
            .into_iter()
            .filter(|&d| Split::of(d) == Some(self))
            .collect()
    }
}

pub fn in_calendar(date: Date) -> bool {
    (FIRST_DAY..=LAST_DAY).contains(&date)
}

/// `first..=last`, every day.
pub fn days_between(first: Date, last: Date) -> Vec<Date> {
    let mut days = Vec::new();
    let mut d = first;
    while d <= last {
        days.push(d);
        match d.tomorrow() {
            Ok(next) => d = next,
            Err(_) => break,
        }
    }
    days
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum CalendarError {
    #[error("{0} is outside the calendar ({FIRST_DAY} to {LAST_DAY})")]
    OutsideCalendar(Date),
    #[error("{file}:{line}: {message}")]
    Row {
        file: String,
        line: usize,
        message: String,
    },
    #[error("{0}")]
    Day(#[from] ScenarioError),
    #[error("{region} {date}: its month ({month}) is not loaded")]
    NotLoaded {
        region: String,
        date: Date,
        month: String,
    },
    #[error(
        "{region} {date}: not in the calendar's data (the import left it out; its manifest says why)"
    )]
    LeftOut { region: String, date: Date },
    #[error("{file}: holds {date}, which is not in {month}")]
    WrongMonth {
        file: String,
        date: Date,
        month: String,
    },
}

/// The days of the calendar a caller has loaded, by region and date. The core reads no files:
/// callers hand it region-month files' text (the trainer from `data/calendar/`, the page from
/// what it fetched), a month at a time.
#[derive(Clone, Debug, Default)]
pub struct Calendar {
    days: BTreeMap<(String, Date), Day>,
    months: std::collections::BTreeSet<(String, String)>,
}

impl Calendar {
    pub fn has_month(&self, region: &str, month: &str) -> bool {
        self.months
            .contains(&(region.to_string(), month.to_string()))
    }

    /// Add `region`'s month `month` (`YYYY-MM`) from a region-month file's text; returns how
    /// many days it holds. Every day must be whole, valid and of that month.
    pub fn add_month(
        &mut self,
        region: &str,
        month: &str,
        text: &str,
        file: &str,
    ) -> Result<usize, CalendarError> {
        let days = month_from_csv(text, file)?;
        if let Some(date) = days.keys().find(|d| month_of(**d) != month) {
            return Err(CalendarError::WrongMonth {
                file: file.to_string(),
                date: *date,
                month: month.to_string(),
            });
        }
        let count = days.len();
        for (date, day) in days {
            self.days.insert((region.to_string(), date), day);
        }
        self.months.insert((region.to_string(), month.to_string()));
        Ok(count)
    }

    /// Every loaded day, by region and date.
    pub fn days(&self) -> impl Iterator<Item = (&str, Date, &Day)> {
        self.days
            .iter()
            .map(|((region, date), day)| (region.as_str(), *date, day))
    }

    /// `region`'s day `date`: of a month not loaded (outside the calendar, or not fetched), or
    /// left out at import, an error that says which. A month loaded from the caller's own files
    /// serves its days wherever they lie: a day after the test months (AEMO's later months,
    /// imported by the user) is a day outside the split, used by no training or choice.
    pub fn day(&self, region: &str, date: Date) -> Result<&Day, CalendarError> {
        let month = month_of(date);
        if !self.has_month(region, &month) {
            if !in_calendar(date) {
                return Err(CalendarError::OutsideCalendar(date));
            }
            return Err(CalendarError::NotLoaded {
                region: region.to_string(),
                date,
                month,
            });
        }
        self.days
            .get(&(region.to_string(), date))
            .ok_or_else(|| CalendarError::LeftOut {
                region: region.to_string(),
                date,
            })
    }
}

/// `YYYY-MM` of a date: the region-month a day is shipped in.
pub fn month_of(date: Date) -> String {
    format!("{:04}-{:02}", date.year(), date.month())
}

/// The region-month file's text for `days` (in date order).
pub fn month_to_csv(days: &BTreeMap<Date, Day>) -> String {
    let mut out = format!("date,{}\n", DAY_CSV_HEADER.join(","));
    for (date, day) in days {
        for line in day.to_csv_string().lines().skip(1) {
            out.push_str(&format!("{date},{line}\n"));
        }
    }
    out
}

/// The days of a region-month file. Every day must be whole (its `interval` counting 0..48)
/// and valid; errors name the file and line.
pub fn month_from_csv(text: &str, file: &str) -> Result<BTreeMap<Date, Day>, CalendarError> {
    let row_error = |line: usize, message: String| CalendarError::Row {
        file: file.to_string(),
        line,
        message,
    };
    let mut lines = text.lines().enumerate();
    let expected = format!("date,{}", DAY_CSV_HEADER.join(","));
    match lines.next() {
        Some((_, header)) if header.trim() == expected => {}
        other => {
            return Err(row_error(
                1,
                format!(
                    "header `{}` is not `{expected}`",
                    other.map_or("", |(_, h)| h)
                ),
            ));
        }
    }
    // Each day's rows, as a day CSV of its own, parsed by `Day::from_csv_str`.
    let mut by_date: BTreeMap<Date, (usize, String)> = BTreeMap::new();
    for (index, line) in lines {
        let Some((date, rest)) = line.split_once(',') else {
            return Err(row_error(index + 1, format!("`{line}` has no date column")));
        };
        let date: Date = date
            .trim()
            .parse()
            .map_err(|_| row_error(index + 1, format!("date `{date}` is not YYYY-MM-DD")))?;
        let (_, rows) = by_date
            .entry(date)
            .or_insert_with(|| (index + 1, format!("{}\n", DAY_CSV_HEADER.join(","))));
        rows.push_str(rest);
        rows.push('\n');
    }
    by_date
        .into_iter()
        .map(|(date, (line, rows))| {
            let day = Day::from_csv_str(&rows, &format!("{file} ({date}, from line {line})"))?;
            Ok((date, day))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use jiff::civil::date;

    #[test]
    fn the_split_has_its_spec_boundaries() {
        assert_eq!(Split::of(date(2021, 12, 31)), None);
        assert_eq!(Split::of(date(2022, 1, 1)), Some(Split::Train));
        assert_eq!(Split::of(date(2023, 1, 6)), Some(Split::Train));
        assert_eq!(Split::of(date(2023, 1, 7)), Some(Split::Validation));
        assert_eq!(Split::of(date(2023, 1, 14)), Some(Split::Validation));
        assert_eq!(Split::of(date(2023, 6, 13)), Some(Split::Validation));
        assert_eq!(Split::of(date(2023, 12, 31)), Some(Split::Train));
        assert_eq!(Split::of(date(2023, 12, 30)), Some(Split::Validation));
        assert_eq!(Split::of(date(2022, 1, 7)), Some(Split::Train));
        assert_eq!(Split::of(date(2024, 1, 1)), Some(Split::Test));
        assert_eq!(Split::of(date(2024, 4, 30)), Some(Split::Test));
        assert_eq!(Split::of(date(2024, 5, 1)), None);
        // 52 sevenths of 2023 and the paper's day; 121 days of 2024.
        assert_eq!(Split::Validation.days().len(), 53);
        assert_eq!(Split::Test.days().len(), 121);
        assert_eq!(Split::Train.days().len(), 365 + 365 - 53);
    }

    #[test]
    fn the_calendar_answers_by_date_and_says_why_not() {
        let day = Day::new(
            0.5,
            vec![1000.0; 48],
            vec![0.0; 48],
            vec![0.1; 48],
            vec![0.02; 48],
            "d",
        )
        .unwrap();
        let text = month_to_csv(&BTreeMap::from([(date(2023, 6, 13), day.clone())]));
        let mut calendar = Calendar::default();
        assert!(matches!(
            calendar.day("SA", date(2023, 6, 13)),
            Err(CalendarError::NotLoaded { .. })
        ));
        assert_eq!(
            calendar
                .add_month("SA", "2023-06", &text, "SA/2023-06.csv")
                .unwrap(),
            1
        );
        assert_eq!(calendar.day("SA", date(2023, 6, 13)).unwrap(), &day);
        let err = calendar
            .day("SA", date(2023, 6, 14))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("SA 2023-06-14: not in the calendar's data"),
            "{err}"
        );
        let err = calendar
            .day("SA", date(2024, 5, 1))
            .unwrap_err()
            .to_string();
        assert_eq!(
            err,
            "2024-05-01 is outside the calendar (2022-01-01 to 2024-04-30)"
        );
        assert!(matches!(
            calendar.add_month("SA", "2023-07", &text, "x"),
            Err(CalendarError::WrongMonth { .. })
        ));
        // A later month the user imported serves its days; they are outside the split.
        let later = month_to_csv(&BTreeMap::from([(date(2024, 5, 1), day.clone())]));
        calendar
            .add_month("SA", "2024-05", &later, "SA/2024-05.csv")
            .unwrap();
        assert_eq!(calendar.day("SA", date(2024, 5, 1)).unwrap(), &day);
        assert_eq!(Split::of(date(2024, 5, 1)), None);
        assert!(matches!(
            calendar.day("SA", date(2024, 5, 2)),
            Err(CalendarError::LeftOut { .. })
        ));
    }

    #[test]
    fn a_month_file_round_trips_and_bad_rows_are_named() {
        let day = |k: f64| {
            Day::new(
                0.5,
                vec![1000.0 + k; 48],
                vec![0.0; 48],
                vec![0.1; 48],
                vec![0.02; 48],
                "d",
            )
            .unwrap()
        };
        let days = BTreeMap::from([(date(2023, 6, 1), day(1.0)), (date(2023, 6, 3), day(3.0))]);
        let text = month_to_csv(&days);
        assert_eq!(month_from_csv(&text, "m.csv").unwrap(), days);
        let cut: String = text.lines().take(60).map(|l| format!("{l}\n")).collect();
        let err = month_from_csv(&cut, "m.csv").unwrap_err().to_string();
        assert!(err.contains("m.csv (2023-06-03, from line 50)"), "{err}");
        let bad = text.replacen("2023-06-03", "2023-13-03", 1);
        let err = month_from_csv(&bad, "m.csv").unwrap_err().to_string();
        assert!(err.contains("m.csv:50: date `2023-13-03`"), "{err}");
    }
}
