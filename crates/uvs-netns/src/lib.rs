//! A network of its own on one machine, for tests and benches: [`Netns`], one namespace whose
//! only network is its loopback, with multicast on (DDS discovery stays inside it); and
//! [`NetnsPair`], two hosts: two network namespaces, `a` and `b`, joined by a veth pair whose
//! ends have the addresses given (they exist only inside the namespaces, so nothing outside
//! them is ever talked to). The link can be narrowed by `tc` (token bucket) and made lossy by
//! nftables; the kernel here has no `netem`, so a fixed delay is not among them. Everything is
//! removed when the [`NetnsPair`] is dropped, however its user ends (deleting a namespace
//! deletes its end of the pair, and the pair with it).
//!
//! Needs CAP_NET_ADMIN and `ip` (iproute2); [`NetnsPair::limit`] also needs `tc` and `nft`.

use std::process::{Command, Stdio};

/// Runs `ip ARGS`; the error says what failed.
fn ip(args: &[&str]) -> Result<(), String> {
    let o = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr).trim()
        ))
    }
}

/// Two namespaces joined by a veth pair (see the crate docs).
#[derive(Debug)]
pub struct NetnsPair {
    /// The first namespace's name.
    pub a: String,
    /// The second namespace's name.
    pub b: String,
    /// The address of `a`'s end (without its prefix length).
    pub a_addr: String,
    /// The address of `b`'s end.
    pub b_addr: String,
    /// `b`'s end of the veth pair.
    b_link: String,
}

impl NetnsPair {
    /// Creates `uvs{role}{tag}{pid}` namespaces for the roles `a_role` and `b_role` (short
    /// words: the names are limited to what `ip` takes), with `a_cidr` and `b_cidr` (e.g.
    /// `10.77.0.1/24`) on their ends of the pair.
    pub fn create(
        tag: &str,
        (a_role, a_cidr): (&str, &str),
        (b_role, b_cidr): (&str, &str),
    ) -> Result<Self, String> {
        let id = format!("{tag}{}", std::process::id());
        let (va, vb) = (
            format!("uv{}{id}", &a_role[..1]),
            format!("uv{}{id}", &b_role[..1]),
        );
        let addr = |cidr: &str| cidr.split('/').next().unwrap_or(cidr).to_owned();
        let pair = NetnsPair {
            a: format!("uvs{a_role}{id}"),
            b: format!("uvs{b_role}{id}"),
            a_addr: addr(a_cidr),
            b_addr: addr(b_cidr),
            b_link: vb.clone(),
        };
        // Every step after the first is undone by the drop, whichever fails.
        ip(&["netns", "add", &pair.a])?;
        ip(&["netns", "add", &pair.b])?;
        ip(&["link", "add", &va, "type", "veth", "peer", "name", &vb])?;
        ip(&["link", "set", &va, "netns", &pair.a])?;
        ip(&["link", "set", &vb, "netns", &pair.b])?;
        for (ns, dev, cidr) in [(&pair.a, &va, a_cidr), (&pair.b, &vb, b_cidr)] {
            ip(&["-n", ns, "addr", "add", cidr, "dev", dev])?;
            ip(&["-n", ns, "link", "set", dev, "up"])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(pair)
    }

    /// `program` run inside namespace `ns` (one of [`a`](Self::a), [`b`](Self::b)).
    pub fn command(ns: &str, program: &str) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns, program]);
        c
    }

    /// Narrows what `b` sends to `rate` (tc's token bucket on its end of the link, e.g.
    /// `20mbit`) and loses `loss_percent` % of its packets to `a` at random (nftables).
    pub fn limit(&self, rate: &str, loss_percent: u32) -> Result<(), String> {
        ip(&[
            "netns",
            "exec",
            &self.b,
            "tc",
            "qdisc",
            "add",
            "dev",
            &self.b_link,
            "root",
            "tbf",
            "rate",
            rate,
            "burst",
            "64kb",
            "latency",
            "200ms",
        ])?;
        let rules = format!(
            "table inet uvsloss {{\n  chain out {{\n    type filter hook output priority 0; policy accept;\n    ip daddr {} numgen random mod 100 < {loss_percent} drop\n  }}\n}}\n",
            self.a_addr
        );
        let mut nft = Self::command(&self.b, "nft")
            .args(["-f", "-"])
            .stdin(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| format!("nft: {e}"))?;
        if let Some(mut stdin) = nft.stdin.take() {
            std::io::Write::write_all(&mut stdin, rules.as_bytes())
                .map_err(|e| format!("nft: {e}"))?;
        }
        let o = nft.wait_with_output().map_err(|e| format!("nft: {e}"))?;
        if !o.status.success() {
            return Err(format!(
                "nft: {}",
                String::from_utf8_lossy(&o.stderr).trim()
            ));
        }
        Ok(())
    }
}

impl Drop for NetnsPair {
    fn drop(&mut self) {
        for ns in [&self.a, &self.b] {
            let _ = ip(&["netns", "del", ns]);
        }
    }
}

/// One network namespace, `uvs{tag}{pid}`, whose only network is its loopback, up and with
/// multicast on (a route for 224.0.0.0/4 on it): DDS's discovery reaches every process inside
/// and nothing outside. Removed when dropped.
#[derive(Debug)]
pub struct Netns {
    /// Its name.
    pub name: String,
}

impl Netns {
    /// Creates it (see the type's docs).
    pub fn create(tag: &str) -> Result<Self, String> {
        let ns = Netns {
            name: format!("uvs{tag}{}", std::process::id()),
        };
        ip(&["netns", "add", &ns.name])?;
        // Undone by the drop from here on, whichever step fails.
        ip(&["-n", &ns.name, "link", "set", "lo", "up"])?;
        ip(&["-n", &ns.name, "link", "set", "lo", "multicast", "on"])?;
        ip(&["-n", &ns.name, "route", "add", "224.0.0.0/4", "dev", "lo"])?;
        Ok(ns)
    }

    /// `program` run inside it.
    pub fn command(&self, program: &str) -> Command {
        NetnsPair::command(&self.name, program)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = ip(&["netns", "del", &self.name]);
    }
}
