//! Remote workers authenticated: mutual TLS and a shared secret admit only
//! the workers that hold the run's credentials; the admitted one trains bit
//! for bit like a local worker, the rest get no answer.

use super::remote::{config, free_endpoint, join_options, temp, train_locally, train_with_remote};
use crate::support;
use crate::support::fingerprint;
use learner::checkpoint::Checkpoint;
use rfsr_common::link::{join, JoinOptions, LinkError};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// A certificate authority made for one test: its certificate (PEM) and a
/// way to sign leaf certificates with it.
struct Authority {
    pem: String,
    issuer: rcgen::Issuer<'static, rcgen::KeyPair>,
}

impl Authority {
    fn new(name: &str) -> Authority {
        let mut params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
        params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
        params
            .distinguished_name
            .push(rcgen::DnType::CommonName, name);
        let key = rcgen::KeyPair::generate().unwrap();
        let pem = params.self_signed(&key).unwrap().pem();
        Authority {
            pem,
            issuer: rcgen::Issuer::new(params, key),
        }
    }

    /// A leaf certificate for `name` and its private key, both PEM.
    fn leaf(&self, name: &str) -> (String, String) {
        let params = rcgen::CertificateParams::new(vec![name.to_string()]).unwrap();
        let key = rcgen::KeyPair::generate().unwrap();
        let cert = params.signed_by(&key, &self.issuer).unwrap();
        (cert.pem(), key.serialize_pem())
    }
}

/// Writes the zenoh config `body` (JSON5) to `dir/name`.
fn zenoh_file(dir: &Path, name: &str, body: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, body).unwrap();
    path
}

/// The learner's run when remote workers try to join it one after the
/// other, the `bad` ones first (each must give up without an answer), then
/// the `good` one, which must train the run bit for bit like local workers.
fn admits_only(
    name: &str,
    listen: &str,
    learner_config: &Path,
    good: JoinOptions,
    bad: Vec<(&str, JoinOptions)>,
) {
    let c = config();
    let steps = 3 * (c.ppo.n_steps * c.ppo.envs) as u64;
    let (a, b) = (
        temp(&format!("{name}-local")),
        temp(&format!("{name}-remote")),
    );
    let local = train_locally(&c, a.to_path_buf(), steps);
    let stop = AtomicBool::new(false);
    let mut admitted = Vec::new();
    let (remote, joined) = std::thread::scope(|s| {
        let learner = s.spawn(|| {
            train_with_remote(
                &c,
                b.to_path_buf(),
                listen,
                Some(learner_config.into()),
                steps,
            )
        });
        let strangers: Vec<_> = bad
            .iter()
            .map(|(what, opts)| (*what, s.spawn(|| join(opts, &stop, |_| {}))))
            .collect();
        // No assertion inside the scope: a stranger let in trains the run in
        // the good worker's place (which is then refused), and the run ends.
        for (what, stranger) in strangers {
            match stranger.join().expect("a stranger's thread") {
                // zenoh reports a refused handshake or password as no
                // answer; the message names the credentials as a cause.
                Err(e @ LinkError::NoLearner { .. }) if e.to_string().contains("credentials") => {}
                Err(e) => admitted.push(format!("{what}: expected no answer, got: {e}")),
                Ok(j) => admitted.push(format!("{what} joined slot {}", j.reply.slot)),
            }
        }
        let joined = join(&good, &stop, |_| {});
        (learner.join().expect("the learner's thread"), joined)
    });
    assert!(admitted.is_empty(), "{admitted:?}");
    let (remote, joined) = match (remote, joined) {
        (Ok(r), Ok(j)) => (r, j),
        (r, j) => panic!(
            "the learner: {:?}; the admitted worker (which should end when the run does): {:?}",
            r.err(),
            j.err()
        ),
    };
    assert_eq!((joined.reply.slot, joined.reply.workers), (1, 2));
    assert_eq!(remote.counters.accepted, 2 * remote.updates as u64);
    assert_eq!(remote.counters.dropped() + remote.counters.remote_lost, 0);
    let ckpt = |d: &Path| Checkpoint::load(&d.join("checkpoint.json")).unwrap();
    assert!(
        fingerprint(&remote, &ckpt(&b)) == fingerprint(&local, &ckpt(&a)),
        "the admitted worker trained differently from a local one"
    );
}

/// A port on 127.0.0.1 that nothing listens on right now.
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// Mutual TLS with certificates made here (rcgen): a CA, the learner's
/// certificate for `localhost`, a worker's; and a second CA with a worker
/// certificate of its own. The worker with the run's certificates trains bit
/// for bit like a local one; one without a certificate, one with the other
/// CA's and one on plain tcp get no answer (the TLS handshake refuses them
/// before any rfsr message), and the run is unaffected.
#[test]
fn mutual_tls_admits_only_workers_with_the_runs_certificates() {
    let _network = support::network();
    let dir = temp("mtls");
    std::fs::create_dir_all(&dir).unwrap();
    let (ca, other) = (Authority::new("rfsr test CA"), Authority::new("another CA"));
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let ca_pem = write("ca.pem", &ca.pem);
    let (cert, key) = ca.leaf("localhost");
    let (learner_cert, learner_key) = (write("learner.pem", &cert), write("learner.key", &key));
    let (cert, key) = ca.leaf("worker");
    let (worker_cert, worker_key) = (write("worker.pem", &cert), write("worker.key", &key));
    let (cert, key) = other.leaf("worker");
    let (stranger_cert, stranger_key) = (write("other.pem", &cert), write("other.key", &key));
    let tls = |fields: String| format!("{{ transport: {{ link: {{ tls: {{ {fields} }} }} }} }}");
    let learner = zenoh_file(
        &dir,
        "learner.json5",
        &tls(format!(
            "root_ca_certificate: {ca_pem:?}, listen_certificate: {learner_cert:?}, \
             listen_private_key: {learner_key:?}, enable_mtls: true"
        )),
    );
    let client = |name: &str, cert: &str, key: &str| {
        zenoh_file(
            &dir,
            name,
            &tls(format!(
                "root_ca_certificate: {ca_pem:?}, connect_certificate: {cert:?}, \
                 connect_private_key: {key:?}, enable_mtls: true"
            )),
        )
    };
    let port = free_port();
    let endpoint = format!("tls/localhost:{port}");
    let with = |tag: &str, connect: &str, config: Option<PathBuf>, secs: u64| JoinOptions {
        connect: connect.into(),
        zenoh_config: config,
        timeout: Duration::from_secs(secs),
        ..join_options(connect, tag)
    };
    let good = with(
        "good",
        &endpoint,
        Some(client("worker.json5", &worker_cert, &worker_key)),
        60,
    );
    let no_cert = zenoh_file(
        &dir,
        "no-cert.json5",
        &tls(format!("root_ca_certificate: {ca_pem:?}")),
    );
    let other_ca = client("other.json5", &stranger_cert, &stranger_key);
    admits_only(
        "mtls",
        &endpoint,
        &learner,
        good,
        vec![
            (
                "a worker without a certificate",
                with("nocert", &endpoint, Some(no_cert), 6),
            ),
            (
                "a worker with another CA's certificate",
                with("otherca", &endpoint, Some(other_ca), 6),
            ),
            (
                "a worker on plain tcp",
                with("tcp", &format!("tcp/localhost:{port}"), None, 6),
            ),
        ],
    );
}

/// A shared secret (zenoh's user-password authentication): the learner holds
/// a dictionary, a worker presents a user and a password. The right password
/// trains bit for bit like a local worker; a wrong one, an unknown user and
/// none at all get no answer, and the run is unaffected.
#[test]
fn a_shared_secret_admits_only_workers_that_know_it() {
    let _network = support::network();
    let dir = temp("usrpwd");
    std::fs::create_dir_all(&dir).unwrap();
    let dictionary = dir.join("passwords");
    std::fs::write(&dictionary, "worker:correct-horse-battery-staple\n").unwrap();
    let learner = zenoh_file(
        &dir,
        "learner.json5",
        &format!(
            "{{ transport: {{ auth: {{ usrpwd: {{ dictionary_file: {:?} }} }} }} }}",
            dictionary.display().to_string()
        ),
    );
    let credentials = |name: &str, user: &str, password: &str| {
        zenoh_file(
            &dir,
            name,
            &format!(
                "{{ transport: {{ auth: {{ usrpwd: {{ user: {user:?}, password: {password:?} }} }} }} }}"
            ),
        )
    };
    let endpoint = free_endpoint();
    let with = |tag: &str, config: Option<PathBuf>, secs: u64| JoinOptions {
        zenoh_config: config,
        timeout: Duration::from_secs(secs),
        ..join_options(&endpoint, tag)
    };
    let good = with(
        "good",
        Some(credentials(
            "good.json5",
            "worker",
            "correct-horse-battery-staple",
        )),
        60,
    );
    admits_only(
        "usrpwd",
        &endpoint,
        &learner,
        good,
        vec![
            (
                "a wrong password",
                with(
                    "wrong",
                    Some(credentials("wrong.json5", "worker", "tr0ub4dor")),
                    6,
                ),
            ),
            (
                "an unknown user",
                with(
                    "user",
                    Some(credentials(
                        "user.json5",
                        "mallory",
                        "correct-horse-battery-staple",
                    )),
                    6,
                ),
            ),
            ("no credentials", with("none", None, 6)),
        ],
    );
}
