//! Memory accounting. Every stage declares the bytes it will hold before it runs; the plan checks the
//! sum against `--mem` and fails before any I/O, naming the stage and the minimum that would work.

use crate::{Error, Result};

/// Resident bytes of the process before any stage allocates: code, libraries, thread stacks,
/// allocator slack, and the pages of the mapped file that one read touches; fv-prep and fv-render
/// plan with the same base. Checked from outside by tests/mem_budget.rs, which runs both tools at
/// the smallest budget their plans accept under a hard cgroup limit of the budget + 10 % and asserts
/// peak RSS ≤ `--mem`.
pub const BASE_BYTES: u64 = 24 << 20;

/// One line of a memory plan: what holds the bytes and how many.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Item {
    pub what: String,
    pub bytes: u64,
}

/// The bytes held at the same time during one phase of a run.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Phase {
    pub name: String,
    pub items: Vec<Item>,
}

impl Phase {
    pub fn new(name: &str) -> Phase {
        Phase {
            name: name.to_string(),
            items: vec![Item { what: "base (code, threads, allocator)".into(), bytes: BASE_BYTES }],
        }
    }
    pub fn add(&mut self, what: impl Into<String>, bytes: u64) -> &mut Self {
        self.items.push(Item { what: what.into(), bytes });
        self
    }
    pub fn total(&self) -> u64 {
        self.items.iter().map(|i| i.bytes).fold(0u64, u64::saturating_add)
    }
    /// Fails with the stage and the minimum when the phase does not fit in `mem`.
    pub fn check(&self, mem: u64) -> Result<()> {
        let t = self.total();
        if t > mem {
            Err(Error::budget(self.name.clone(), t, mem))
        } else {
            Ok(())
        }
    }
}

/// Saturating byte arithmetic for plans: sizes come from validated headers but products of several
/// of them can still exceed u64 on absurd requests, and such a plan must fail the budget, not wrap.
pub fn bytes(factors: &[u64]) -> u64 {
    factors.iter().fold(1u64, |a, &b| a.saturating_mul(b))
}

/// Worker threads for `requested` (0 = one per available core), as every planned stage counts them.
pub fn resolve_threads(requested: usize) -> usize {
    match requested {
        0 => std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        t => t,
    }
}
