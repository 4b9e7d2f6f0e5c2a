//! One client cannot stall the others, and a push its sender gave up on is not stored later
//! (docs/service.md, "What a wrong or hostile client gets"), against a real learner process:
//!
//! 1. `eight_large_pushes_on_one_connection_stall_no_one` — 8 concurrent ~60 MiB unary pushes on
//!    one HTTP/2 connection (more than the 256 MiB decode budget holds at once) while another
//!    client sends a 20 MiB batch and then a 2-transition batch on its own connection: every push
//!    is answered (none hangs to its deadline), the other client's within seconds, and
//!    the experiment holds exactly the transitions of the pushes answered OK.
//! 2. `a_push_whose_sender_gave_up_is_not_stored` — a batch queued behind a learner busy with the
//!    updates it owes (learner pace), sent with a 1 s deadline: the sender sees DEADLINE_EXCEEDED,
//!    the learner does not store it when it gets to it (`concerto_batches_abandoned_total`), and
//!    the same batch sent again is accepted as new, not acknowledged as a duplicate.

use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use bytes::Bytes;
use concerto_integration::raw::{self, Checks, Raw};
use concerto_integration::*;
use tonic::Code;

/// Transitions of a ~`mib` MiB zero batch for observations of `od` floats.
fn count_for(mib: usize, od: usize) -> usize {
    (mib << 20) / (4 * (2 * od + 4 + 1) + 1)
}

#[test]
fn eight_large_pushes_on_one_connection_stall_no_one() -> Result<()> {
    let _g = serial();
    let dir = scratch("stall-one-connection");
    let log = dir.join("learner.log");
    let l = start_learner(&dir.join("data"), free_port(), free_port(), 600.0, &log)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(4)
        .enable_all()
        .build()?;
    let mut c = Checks::new("one connection");
    let spec = "[sac]\nreplay_capacity = 250000\nupdates_per_transition = 0.0\n";
    let (results, other, big) = rt.block_on(async {
        let r = raw::connect_serving(&l.url, Duration::from_secs(30)).await?;
        for id in ["big", "other"] {
            r.create(id, raw::spec(spec))
                .await
                .map_err(|s| anyhow!("create {id}: {}", raw::show(&s)))?;
        }
        let od = r
            .register("big", 99)
            .await
            .map_err(|s| anyhow!("{}", raw::show(&s)))?
            .obs_dim as usize;
        let count = count_for(60, od);
        let zeros = Bytes::from(vec![0u8; count * od * 4]);
        // One connection: every clone of a `Raw` shares its channel.
        let one = Raw::connect_with(&l.url, Duration::from_secs(120)).await?;
        let t0 = Instant::now();
        let mut tasks = Vec::new();
        for w in 1..=8u32 {
            let frame = raw::zero_batch_frame("big", w, 1, count, od, &zeros);
            let one = one.clone();
            tasks.push(tokio::spawn(async move {
                let res = one.push_bytes(frame).await.map(|a| a.accepted);
                (w, res, t0.elapsed())
            }));
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
        // The other client, on its own connection.
        let own = Raw::connect_with(&l.url, Duration::from_secs(30)).await?;
        let n20 = count_for(20, od);
        let z20 = Bytes::from(vec![0u8; n20 * od * 4]);
        let t = Instant::now();
        let a = own
            .push_bytes(raw::zero_batch_frame("other", 1, 1, n20, od, &z20))
            .await;
        let a_took = t.elapsed();
        let t = Instant::now();
        let b = own.push(&raw::batch("other", 1, 2, 2, od, Some(0.1))).await;
        let b_took = t.elapsed();
        let mut results = Vec::new();
        for task in tasks {
            results.push(task.await?);
        }
        let big = r
            .get_experiment("big")
            .await
            .map_err(|s| anyhow!("{}", raw::show(&s)))?;
        anyhow::Ok((
            results,
            [
                (n20, a.map(|a| a.accepted), a_took),
                (2, b.map(|a| a.accepted), b_took),
            ],
            (big.transitions_accepted, count),
        ))
    })?;
    let mut stored = 0u64;
    for (w, res, took) in &results {
        let fine = match res {
            Ok(n) => {
                stored += u64::from(*n);
                true
            }
            Err(s) => matches!(s.code(), Code::ResourceExhausted | Code::Unavailable),
        };
        c.check(
            fine,
            format!(
                "push of ~60 MiB by worker {w} on the shared connection: OK, RESOURCE_EXHAUSTED or UNAVAILABLE (not left to its deadline); got {} after {took:.1?}",
                raw::outcome(res)
            ),
        );
    }
    for (i, (n, res, took)) in other.iter().enumerate() {
        c.check(
            matches!(res, Ok(a) if *a as usize == *n) && *took < Duration::from_secs(20),
            format!(
                "the other client's batch {} ({n} transitions) on its own connection: accepted within 20 s; got {} after {took:.1?}",
                i + 1,
                match res {
                    Ok(a) => format!("OK (accepted {a})"),
                    Err(s) => raw::show(s),
                }
            ),
        );
    }
    let (accepted, count) = big;
    c.check(
        accepted == stored,
        format!(
            "`big` holds the transitions of the pushes answered OK ({stored}, {count} each); it holds {accepted}"
        ),
    );
    let mut l = l;
    c.check(l.proc.running(), "the learner process is alive");
    l.proc.kill9();
    // The write-ahead log of these pushes is hundreds of MiB: do not keep it.
    let _ = std::fs::remove_dir_all(dir.join("data"));
    c.finish();
    Ok(())
}

#[test]
fn a_push_whose_sender_gave_up_is_not_stored() -> Result<()> {
    let _g = serial();
    let dir = scratch("stall-abandoned");
    let log = dir.join("learner.log");
    let l = start_learner(&dir.join("data"), free_port(), free_port(), 600.0, &log)?;
    let rt = tokio::runtime::Runtime::new()?;
    let mut c = Checks::new("abandoned push");
    // Learner pace: the thread runs the updates a batch earns before it takes the next.
    let spec = "[sac]\nlearning_starts = 64\nupdates_per_transition = 16\n";
    let first = 512usize;
    rt.block_on(async {
        let r = raw::connect_serving(&l.url, Duration::from_secs(30)).await?;
        r.create("paced", raw::spec(spec))
            .await
            .map_err(|s| anyhow!("create: {}", raw::show(&s)))?;
        let od = r.register("paced", 99).await.map_err(|s| anyhow!("{}", raw::show(&s)))?.obs_dim
            as usize;
        let patient = Raw::connect_with(&l.url, Duration::from_secs(300)).await?;
        let busy = {
            let p = patient.clone();
            let b = raw::batch("paced", 1, 1, first, od, Some(0.1));
            tokio::spawn(async move { p.push(&b).await })
        };
        // The first batch owes ~7,000 updates: the thread is busy with them for seconds.
        tokio::time::sleep(Duration::from_millis(500)).await;
        let hasty = Raw::connect_with(&l.url, Duration::from_secs(1)).await?;
        let late = raw::batch("paced", 2, 1, 4, od, Some(0.1));
        let h = hasty.push(&late).await;
        c.check(
            // tonic's client reports its own deadline as CANCELLED, the server's as
            // DEADLINE_EXCEEDED.
            raw::is_code(&h, Code::DeadlineExceeded) || raw::is_code(&h, Code::Cancelled),
            format!(
                "a push sent with a 1 s deadline behind a busy learner: DEADLINE_EXCEEDED or CANCELLED; got {}",
                raw::outcome(&h)
            ),
        );
        let b = busy.await?;
        c.check(
            matches!(&b, Ok(a) if a.accepted as usize == first),
            format!(
                "the first batch is accepted once its updates are done; got {}",
                raw::outcome(&b)
            ),
        );
        // The same batch again: the thread takes it after the abandoned one.
        let again = patient.push(&late).await;
        c.check(
            matches!(&again, Ok(a) if a.accepted == 4 && !a.duplicate),
            format!(
                "the same batch sent again is accepted as new (4, not a duplicate); got {}",
                match &again {
                    Ok(a) => format!("accepted {}, duplicate {}", a.accepted, a.duplicate),
                    Err(s) => raw::show(s),
                }
            ),
        );
        let s = r.get_experiment("paced").await.map_err(|s| anyhow!("{}", raw::show(&s)))?;
        c.check(
            s.transitions_accepted == first as u64 + 4,
            format!(
                "the abandoned batch was not stored: {} transitions accepted, {} expected",
                s.transitions_accepted,
                first + 4
            ),
        );
        let m = scrape(l.metrics_port).unwrap_or_default();
        let abandoned = raw::sample(&m, "concerto_batches_abandoned_total{experiment=\"paced\"}");
        c.check(
            abandoned == Some(1.0),
            format!("concerto_batches_abandoned_total{{experiment=\"paced\"}} is 1; got {abandoned:?}"),
        );
        anyhow::Ok::<()>(())
    })?;
    let mut l = l;
    c.check(l.proc.running(), "the learner process is alive");
    c.finish();
    Ok(())
}
