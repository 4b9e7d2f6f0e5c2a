//! One experiment of an embedded run: its [`Session`], its benches (concerto-experiment's
//! [`LocalBenches`]: the bench loop) and its run directory (metrics.csv, policies, summary.json,
//! config.json, experiment.json, terminations.csv, and with `--realism` benches.json). A batch is
//! taken in two halves around the owed updates ([`Embedded::take_next`], then `train_together`,
//! then [`Embedded::finish_taken`]) so that the experiments of a matrix can share one group
//! update; alone, the halves are `Session::step`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use concerto_experiment::{Effects, LocalBenches, ResolvedRun, Session, Summary};
use concerto_learner::Publication;
use concerto_rollout::Worker;
use concerto_store::PolicyStore;

use super::metrics_csv;

/// metrics.csv gets one row every this many env steps.
pub const ROW_EVERY: u64 = 1000;

/// The embedded side of a step: the policy store, and the new versions for the benches.
struct TrainEffects<'a> {
    store: &'a PolicyStore,
    published: &'a mut Vec<Publication>,
}

impl Effects for TrainEffects<'_> {
    fn publish(&mut self, p: &Publication) -> Result<(), String> {
        self.store
            .put(p.lineage.version, &p.lineage, &p.weights)
            .map_err(|e| e.to_string())?;
        self.published.push(p.clone());
        Ok(())
    }
}

/// One experiment of `concerto train` and its run directory.
pub struct Embedded {
    pub out: PathBuf,
    session: Session,
    store: PolicyStore,
    benches: LocalBenches,
    published: Vec<Publication>,
    csv: csv::Writer<File>,
    term_log: BufWriter<File>,
    /// benches.json's entries (with `--realism`).
    drawn: Option<Vec<Drawn>>,
}

/// One entry of benches.json: worker `worker` flies `realism` from its env step `from_step` on.
#[derive(serde::Serialize)]
struct Drawn {
    worker: u32,
    from_step: u64,
    realism: concerto_plant::BenchRealism,
}

impl Drawn {
    fn of(w: &Worker) -> Drawn {
        let (realism, from_step) = w.bench();
        Drawn {
            worker: w.id(),
            from_step,
            realism: realism.clone(),
        }
    }
}

fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    std::fs::write(path, serde_json::to_vec_pretty(value)?)
        .with_context(|| format!("cannot write {}", path.display()))
}

impl Embedded {
    /// Creates the run directory `out` and the experiment (`workers` benches).
    pub fn open(run: ResolvedRun, out: &Path, workers: u32) -> Result<Embedded> {
        // The source is read before anything is written: a bad one leaves no run directory.
        let warm = run
            .spec
            .warm_start
            .as_ref()
            .map(crate::warm::read)
            .transpose()?;
        let mut session = Session::new(run.clone())?;
        if let Some(w) = warm {
            let from = w.from.clone();
            session
                .warm_start(&w.spec, &w.weights, w.from)
                .with_context(|| format!("warm start from {from}"))?;
        }
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        write_json(&out.join("config.json"), &run.config)?;
        write_json(&out.join("experiment.json"), &run.spec)?;
        let store_dir = out.join("policies");
        if store_dir.exists() {
            std::fs::remove_dir_all(&store_dir)
                .with_context(|| format!("cannot clear {}", store_dir.display()))?;
        }
        let store = PolicyStore::open(&store_dir)?;
        let spec = session.learner().sac().actor_spec().clone();
        store.set_info("actor_spec", &spec)?;
        store.set_info("run_config", &run.config)?;
        store.set_info("run_spec", &run.spec)?;
        // Each bench is its own draw when the spec has a distribution (`--realism`).
        let benches = LocalBenches::new(&run, spec, workers)?;
        // Which bench each worker flies (its draws of the --realism distribution), from which of
        // its own env steps on; rewritten when a worker redraws.
        let drawn = run
            .benches
            .as_ref()
            .map(|_| benches.workers().map(Drawn::of).collect::<Vec<_>>());
        let csv = metrics_csv::create(&out.join("metrics.csv"))?;
        let mut term_log = BufWriter::new(File::create(out.join("terminations.csv"))?);
        writeln!(term_log, "env_step,worker")?;
        let mut x = Embedded {
            out: out.to_path_buf(),
            session,
            store,
            benches,
            published: Vec::new(),
            csv,
            term_log,
            drawn,
        };
        x.write_benches()?;
        let mut fx = TrainEffects {
            store: &x.store,
            published: &mut x.published,
        };
        x.session.publish_pending(0, &mut fx)?;
        x.hand_out()?;
        Ok(x)
    }

    fn write_benches(&self) -> Result<()> {
        match &self.drawn {
            Some(d) => write_json(&self.out.join("benches.json"), d),
            None => Ok(()),
        }
    }

    pub fn session(&self) -> &Session {
        &self.session
    }

    pub fn session_mut(&mut self) -> &mut Session {
        &mut self.session
    }

    /// Every new version to every bench.
    fn hand_out(&mut self) -> Result<()> {
        self.benches.hand_out(&self.published)?;
        self.published.clear();
        Ok(())
    }

    /// Env step `step` (0-based): the bench whose turn it is flies one 0.5 ms step (its
    /// transitions wait for [`Embedded::take_next`]); a termination and a redraw are recorded.
    pub fn fly(&mut self, step: u64) -> Result<()> {
        let flown = self.benches.fly(step)?;
        if flown.terminated {
            writeln!(self.term_log, "{},{}", step + 1, flown.bench)?;
        }
        if flown.redrawn
            && let Some(d) = self.drawn.as_mut()
            && let Some(w) = self.benches.workers().nth(flown.bench as usize)
        {
            d.push(Drawn::of(w));
            self.write_benches()?;
        }
        Ok(())
    }

    /// Takes the next pending transition as its own batch: `false` if none is left.
    pub fn take_next(&mut self) -> Result<bool> {
        let mut fx = TrainEffects {
            store: &self.store,
            published: &mut self.published,
        };
        Ok(self.benches.take_next(&mut self.session, &mut fx)?)
    }

    /// After the owed updates of a taken batch: the publish loop, new versions to the benches.
    pub fn finish_taken(&mut self) -> Result<()> {
        let mut fx = TrainEffects {
            store: &self.store,
            published: &mut self.published,
        };
        self.benches.finish_taken(&mut self.session, &mut fx)?;
        self.hand_out()
    }

    /// A metrics.csv row after env step `step` (0-based) if one is due.
    pub fn maybe_row(&mut self, step: u64) -> Result<()> {
        if !(step + 1).is_multiple_of(ROW_EVERY) {
            return Ok(());
        }
        let row = self.benches.row(step, &mut self.session);
        self.csv.serialize(row)?;
        Ok(())
    }

    /// Flushes the files, writes summary.json (with its 4000-step evaluation) and returns it.
    pub fn close(mut self, wall_seconds: f64) -> Result<Summary> {
        self.csv.flush()?;
        self.term_log.flush()?;
        self.store.flush()?;
        self.benches.report_all(&mut self.session);
        let summary = self.session.summary(wall_seconds)?;
        write_json(&self.out.join("summary.json"), &summary)?;
        Ok(summary)
    }
}
