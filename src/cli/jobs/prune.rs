//! `spaghetti prune`: retention.

use super::{StoreArgs, print_json, with_store};
use anyhow::Result;
use clap::Args;
use spaghetti::jobs::prune::PruneRule;

/// `spaghetti prune`.
#[derive(Args)]
#[command(group(clap::ArgGroup::new("rule").required(true).multiple(true).args(["before", "keep"])))]
pub struct PruneCommand {
    /// Remove finished jobs that finished before this UTC time: `YYYY-MM-DD` or
    /// `YYYY-MM-DDTHH:MM[:SS]`.
    #[arg(long, value_parser = parse_utc_ms)]
    before: Option<i64>,
    /// Keep the newest N finished jobs.
    #[arg(long)]
    keep: Option<u64>,
    /// Count what would go, remove nothing.
    #[arg(long)]
    dry_run: bool,
    #[command(flatten)]
    store: StoreArgs,
}

/// Milliseconds since the Unix epoch of a UTC date (`YYYY-MM-DD`) or time
/// (`YYYY-MM-DDTHH:MM[:SS]`, optionally ending in `Z`).
fn parse_utc_ms(s: &str) -> Result<i64, String> {
    let bad = || format!("'{s}': expected YYYY-MM-DD or YYYY-MM-DDTHH:MM[:SS] (UTC)");
    let (date, time) = s
        .trim_end_matches('Z')
        .split_once('T')
        .unwrap_or((s, "00:00"));
    let d: Vec<i64> = date
        .split('-')
        .map(|x| x.parse().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    let t: Vec<i64> = time
        .split(':')
        .map(|x| x.parse().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    let ([y, m, day], [hh, mm, ss]) = (
        <[i64; 3]>::try_from(d).map_err(|_| bad())?,
        match t.as_slice() {
            [hh, mm] => [*hh, *mm, 0],
            [hh, mm, ss] => [*hh, *mm, *ss],
            _ => return Err(bad()),
        },
    );
    if !(1..=12).contains(&m) || !(1..=31).contains(&day) || hh > 23 || mm > 59 || ss > 60 {
        return Err(bad());
    }
    // Days from the civil date (Howard Hinnant's algorithm).
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * ((m + 9) % 12) + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Ok(((days * 24 + hh) * 60 + mm) * 60_000 + ss * 1000)
}

/// Removes finished jobs (and what only they need), archives them, reclaims space.
pub fn prune(a: PruneCommand) -> Result<()> {
    with_store(&a.store, async |store| {
        let rule = PruneRule {
            before_ms: a.before,
            keep: a.keep,
        };
        let r = store.prune(rule, a.dry_run).await?;
        if a.store.json {
            return print_json(&r);
        }
        let verb = if a.dry_run { "would remove" } else { "removed" };
        println!(
            "{verb} {} of {} matching finished jobs ({} kept: jobs that remain depend on them), \
             {} events, {} saved shapes, {} job folders",
            r.removed, r.matched, r.kept_for_lineage, r.events, r.shapes, r.folders
        );
        if let Some(archive) = &r.archive {
            println!(
                "archived to {}; store {:.1} MB -> {:.1} MB",
                archive.display(),
                r.store_bytes[0] as f64 / 1e6,
                r.store_bytes[1] as f64 / 1e6
            );
        }
        Ok(())
    })
}
