//! metrics.csv on disk: written by the embedded run, read by `concerto report`, both through
//! [`MetricsRow`] and the `csv` crate.

use std::fs::File;
use std::path::Path;

use anyhow::{Context, Result};
use concerto_experiment::MetricsRow;

/// A new metrics.csv at `path` with its header already written.
pub fn create(path: &Path) -> Result<csv::Writer<File>> {
    let mut w = csv::WriterBuilder::new()
        .has_headers(false)
        .from_path(path)
        .with_context(|| format!("creating {}", path.display()))?;
    w.write_record(MetricsRow::COLUMNS)?;
    Ok(w)
}

/// Every row of the metrics.csv at `path`. A row cut short (a run killed while writing it) ends
/// the reading there.
pub fn read(path: &Path) -> Result<Vec<MetricsRow>> {
    let mut r = csv::Reader::from_path(path).with_context(|| format!("{}", path.display()))?;
    Ok(r.deserialize().map_while(Result::ok).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(step: u64, critic_loss: Option<f32>) -> MetricsRow {
        MetricsRow {
            step,
            avg_reward: if step < 1000 { f64::NAN } else { 0.1 / 3.0 },
            mean_abs_error_deg_1: 1.5,
            mean_abs_error_deg_2: 2.0,
            mean_abs_error_deg_3: 0.1 + 0.2,
            mean_abs_error_deg_4: 1e-9,
            terminations: 1,
            critic_loss,
            actor_loss: critic_loss.map(|c| -c),
            alpha: 0.2,
            updates: step / 2,
            policy_version: 3,
            skipped_updates: 0,
            supervisor_overrides: 7,
        }
    }

    #[test]
    fn the_rows_written_are_the_rows_read_bit_for_bit() -> Result<()> {
        let dir = tempfile::tempdir()?;
        let path = dir.path().join("metrics.csv");
        let rows = vec![row(500, None), row(1000, Some(0.123_456_79))];
        let mut w = create(&path)?;
        for r in &rows {
            w.serialize(r)?;
        }
        w.flush()?;
        drop(w);
        let back = read(&path)?;
        assert_eq!(back.len(), 2);
        assert!(back[0].avg_reward.is_nan() && back[0].critic_loss.is_none());
        assert_eq!(back[1], rows[1]);
        assert_eq!(
            back[1].mean_abs_error_deg_3.to_bits(),
            (0.1f64 + 0.2).to_bits()
        );
        Ok(())
    }

    #[test]
    fn a_run_shorter_than_a_row_has_the_header_and_an_older_run_reads_without_the_new_columns()
    -> Result<()> {
        let dir = tempfile::tempdir()?;
        let path = dir.path().join("metrics.csv");
        drop(create(&path)?);
        assert_eq!(
            std::fs::read_to_string(&path)?.trim_end(),
            MetricsRow::COLUMNS.join(",")
        );
        assert!(read(&path)?.is_empty());
        let old = dir.path().join("old.csv");
        std::fs::write(
            &old,
            "step,avg_reward,mean_abs_error_deg_1,mean_abs_error_deg_2,mean_abs_error_deg_3,mean_abs_error_deg_4,terminations,critic_loss,actor_loss,alpha,updates,policy_version\n500,0.5,1,2,3,4,0,,,0.2,10,1\n",
        )?;
        let rows = read(&old)?;
        assert_eq!(rows.len(), 1);
        assert_eq!((rows[0].step, rows[0].supervisor_overrides), (500, 0));
        Ok(())
    }
}
