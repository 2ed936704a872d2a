//! The odometry ring: the newest readings, looked up by the frame's own sequence number, so an
//! image change is paired with the motion of the same frames (step 1, alignment).

use super::samples::OdometryReading;
use nalgebra::SVector;

/// A ring of the newest odometry readings, looked up by sequence number (never by time).
#[derive(Debug, Clone)]
pub struct OdometryRing<const N: usize> {
    slots: Vec<Option<OdometryReading<N>>>,
}

impl<const N: usize> OdometryRing<N> {
    /// A ring that keeps the newest `capacity` readings.
    pub fn new(capacity: usize) -> Self {
        Self {
            slots: vec![None; capacity.max(1)],
        }
    }

    /// Stores a reading, evicting the one `capacity` ticks older.
    pub fn push(&mut self, reading: OdometryReading<N>) {
        let n = self.slots.len() as u64;
        self.slots[(reading.seq % n) as usize] = Some(reading);
    }

    /// The reading of tick `seq`, if still kept.
    pub fn get(&self, seq: u64) -> Option<SVector<f64, N>> {
        let n = self.slots.len() as u64;
        self.slots[(seq % n) as usize]
            .filter(|r| r.seq == seq)
            .map(|r| r.position)
    }
}
