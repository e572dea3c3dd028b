//! Every iceoryx2 name of a run, spelled once: its services
//! (`rfsr/<run>/<what>`) and its nodes (`rfsr-<run>-<role>`). The transport
//! creates them, the link mirrors the run's services by their prefix, and
//! the tests look for what a run left behind by them.

/// The prefix of every service name of `run` (`rfsr/<run>/`).
pub fn service_prefix(run: &str) -> String {
    format!("rfsr/{run}/")
}

/// The name of `run`'s service `what` (`rfsr/<run>/<what>`).
pub fn service_path(run: &str, what: &str) -> String {
    format!("{}{what}", service_prefix(run))
}

/// The prefix of every node name of `run` (`rfsr-<run>-`).
pub fn node_prefix(run: &str) -> String {
    format!("rfsr-{run}-")
}

/// Node name of the learner of `run`.
pub fn learner_node(run: &str) -> String {
    format!("{}learner", node_prefix(run))
}

/// Node name of worker `worker` of `run`.
pub fn worker_node(run: &str, worker: u32) -> String {
    format!("{}worker-{worker}", node_prefix(run))
}

/// Node name of the link of `run` in one process.
pub fn link_node(run: &str) -> String {
    format!("{}link", node_prefix(run))
}
