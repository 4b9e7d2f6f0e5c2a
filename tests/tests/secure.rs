//! A learner serving TLS and requiring a bearer token, against real workers and CLI clients
//! on 127.0.0.1: the right credentials train; a missing or wrong token is UNAUTHENTICATED and
//! stores nothing; plain text to a TLS port fails; a worker with a wrong token gives up at once
//! instead of retrying. Certificates are made by rcgen (a CA and a server certificate it signed,
//! as a real deployment has).

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Result, bail, ensure};
use concerto_integration::*;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};

/// `ca.pem`, and `server.pem` / `server.key` for localhost and 127.0.0.1, signed by the CA.
fn make_certs(dir: &Path) -> Result<()> {
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name
        .push(DnType::CommonName, "concerto test CA");
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign];
    let ca_key = KeyPair::generate()?;
    std::fs::write(dir.join("ca.pem"), ca.self_signed(&ca_key)?.pem())?;
    let issuer = Issuer::new(ca, ca_key);

    let mut server = CertificateParams::new(vec!["localhost".into(), "127.0.0.1".into()])?;
    server
        .distinguished_name
        .push(DnType::CommonName, "localhost");
    server.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
    let server_key = KeyPair::generate()?;
    let cert = server.signed_by(&server_key, &issuer)?;
    std::fs::write(dir.join("server.pem"), cert.pem())?;
    std::fs::write(dir.join("server.key"), server_key.serialize_pem())?;
    Ok(())
}

/// Run the CLI; (success, stdout, stderr).
fn run(args: &[&str]) -> Result<(bool, String, String)> {
    let out = Command::new(binary()).args(args).output()?;
    Ok((
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    ))
}

/// `concerto experiment status --id sec` with these connection flags.
fn status_with(flags: &[&str]) -> Result<(bool, String, String)> {
    let mut a = vec!["experiment", "status", "--id", "sec"];
    a.extend(flags);
    run(&a)
}

#[test]
fn tls_and_token_guard_the_learner() -> Result<()> {
    let _g = serial();
    let dir = scratch("secure");
    make_certs(&dir)?;
    std::fs::write(dir.join("token"), "s3cret-token\n")?;
    std::fs::write(dir.join("wrong"), "not-the-token\n")?;
    let cfg = small_config(&dir);
    let port = free_port();
    let p = |f: &str| dir.join(f).display().to_string();
    let args: Vec<String> = [
        "learner",
        "--listen",
        &format!("127.0.0.1:{port}"),
        "--data",
        &p("data"),
        "--checkpoint-secs",
        "30",
        "--tls-cert",
        &p("server.pem"),
        "--tls-key",
        &p("server.key"),
        "--token-file",
        &p("token"),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut learner = spawn("learner", &args, &dir.join("learner.log"))?;
    let url = format!("https://localhost:{port}");
    let (ca, token, wrong) = (p("ca.pem"), p("token"), p("wrong"));
    let secure = [
        "--learner",
        url.as_str(),
        "--tls-ca",
        ca.as_str(),
        "--token-file",
        token.as_str(),
    ];

    // The right credentials create the experiment (retrying while the learner starts).
    let cfg_s = cfg.display().to_string();
    let t = Instant::now();
    loop {
        let mut a = vec!["experiment", "create", "--id", "sec", "--config", &cfg_s];
        a.extend(secure);
        match run(&a)? {
            (true, out, _) => {
                assert_eq!(out.trim(), "sec");
                break;
            }
            (false, _, err) if t.elapsed() > Duration::from_secs(30) => bail!("create: {err}"),
            _ => std::thread::sleep(Duration::from_millis(200)),
        }
    }

    // A missing token, a wrong token: UNAUTHENTICATED with a message that says which.
    let (ok, _, err) = status_with(&["--learner", &url, "--tls-ca", &ca])?;
    assert!(
        !ok && err.contains("Unauthenticated") && err.contains("--token-file"),
        "{err}"
    );
    let (ok, _, err) = status_with(&["--learner", &url, "--tls-ca", &ca, "--token-file", &wrong])?;
    assert!(!ok && err.contains("wrong bearer token"), "{err}");
    // Plain text to the TLS port does not get through; https without a CA is refused locally.
    let plain = format!("http://127.0.0.1:{port}");
    let (ok, _, err) = status_with(&["--learner", &plain, "--token-file", &token])?;
    assert!(!ok, "plain text reached a TLS learner");
    assert!(!err.contains("\"transitions_accepted\""), "{err}");
    let (ok, _, err) = status_with(&["--learner", &url, "--token-file", &token])?;
    assert!(!ok && err.contains("--tls-ca"), "{err}");

    // A worker with a wrong token gives up at once (a retry cannot fix it) and stores nothing.
    let mut bad = worker_args(&url, "sec", 7, 500, &dir);
    bad.extend([
        "--tls-ca".into(),
        ca.clone(),
        "--token-file".into(),
        wrong.clone(),
    ]);
    let mut w = spawn("worker-bad", &bad, &dir.join("worker-bad.log"))?;
    assert!(
        !w.wait(Duration::from_secs(30))?,
        "a worker with a wrong token succeeded"
    );
    let log = std::fs::read_to_string(dir.join("worker-bad.log"))?;
    assert!(log.contains("wrong bearer token"), "{log}");

    // The right credentials train over TLS; the learner counts exactly what the worker sent.
    let mut good = worker_args(&url, "sec", 0, 3000, &dir);
    good.extend([
        "--tls-ca".into(),
        ca.clone(),
        "--token-file".into(),
        token.clone(),
    ]);
    let mut w = spawn("worker", &good, &dir.join("worker0.log"))?;
    assert!(w.wait(Duration::from_secs(120))?, "worker over TLS failed");
    let ws = read_json(&dir.join("worker0.json"))?;
    let (ok, out, err) = status_with(&secure)?;
    ensure!(ok, "status: {err}");
    let s: serde_json::Value = serde_json::from_str(&out)?;
    assert!(u(&ws, "acked_transitions") > 0, "{ws}");
    assert_eq!(
        u(&s, "transitions_accepted"),
        u(&ws, "acked_transitions"),
        "{s}"
    );
    let workers = s["workers"].as_array().cloned().unwrap_or_default();
    assert!(
        workers.iter().all(|w| u(w, "worker_id") != 7),
        "the refused worker is in the ledger: {s}"
    );
    learner.sigterm();
    assert!(learner.wait(Duration::from_secs(60))?);
    Ok(())
}
