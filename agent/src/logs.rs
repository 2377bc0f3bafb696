//! The last lines of a node's output, numbered, in a bounded ring: what `pantograph logs`
//! reads from an agent, from any line on.

use std::collections::VecDeque;

/// Lines kept per node.
pub const KEPT_LINES: usize = 2000;
/// A longer line is cut here (a node printing without newlines cannot grow the ring).
pub const MAX_LINE: usize = 4096;

/// Numbered lines; the oldest go first once [`KEPT_LINES`] are kept.
#[derive(Debug, Clone)]
pub struct LogRing {
    lines: VecDeque<String>,
    /// Number of the oldest kept line.
    first: u64,
    capacity: usize,
}

/// Lines from some number on, as a reader gets them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Slice {
    pub first: u64,
    pub lines: Vec<String>,
    pub next: u64,
    pub dropped: u64,
}

impl Default for LogRing {
    fn default() -> Self {
        LogRing::with_capacity(KEPT_LINES)
    }
}

impl LogRing {
    pub fn with_capacity(capacity: usize) -> LogRing {
        LogRing {
            lines: VecDeque::new(),
            first: 0,
            capacity: capacity.max(1),
        }
    }

    pub fn push(&mut self, line: &str) {
        let mut line = line.trim_end_matches(['\n', '\r']).to_string();
        if line.len() > MAX_LINE {
            let mut cut = MAX_LINE;
            while !line.is_char_boundary(cut) {
                cut -= 1;
            }
            line.truncate(cut);
            line.push_str(" [cut]");
        }
        if self.lines.len() == self.capacity {
            self.lines.pop_front();
            self.first += 1;
        }
        self.lines.push_back(line);
    }

    /// Number of the next line to come.
    pub fn next(&self) -> u64 {
        self.first + self.lines.len() as u64
    }

    /// The kept lines numbered `from` on, at most `max` of them.
    pub fn from(&self, from: u64, max: usize) -> Slice {
        let start = from.clamp(self.first, self.next());
        let skip = usize::try_from(start - self.first).unwrap_or(usize::MAX);
        let lines: Vec<String> = self.lines.iter().skip(skip).take(max).cloned().collect();
        Slice {
            first: start,
            next: start + lines.len() as u64,
            lines,
            dropped: start.saturating_sub(from),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reader_gets_every_line_once_and_is_told_what_the_ring_dropped() {
        let mut ring = LogRing::with_capacity(3);
        for i in 0..5 {
            ring.push(&format!("line {i}\n"));
        }
        let all = ring.from(0, 100);
        assert_eq!(all.first, 2);
        assert_eq!(all.lines, ["line 2", "line 3", "line 4"]);
        assert_eq!((all.next, all.dropped), (5, 2));
        // A follower asks from where it stopped: nothing new, nothing dropped.
        let none = ring.from(all.next, 100);
        assert!(none.lines.is_empty());
        assert_eq!((none.first, none.next, none.dropped), (5, 5, 0));
        ring.push("line 5");
        assert_eq!(ring.from(5, 100).lines, ["line 5"]);
        // From beyond the end: nothing, and the reader is put back at the end.
        assert_eq!(ring.from(99, 100).next, 6);
        // A bounded page.
        let page = ring.from(3, 2);
        assert_eq!((page.lines.len(), page.next), (2, 5));
    }

    #[test]
    fn a_huge_line_is_cut_on_a_character_boundary() {
        let mut ring = LogRing::default();
        ring.push(&"é".repeat(MAX_LINE));
        let line = &ring.from(0, 1).lines[0];
        assert!(line.len() <= MAX_LINE + " [cut]".len() && line.ends_with(" [cut]"));
    }
}
