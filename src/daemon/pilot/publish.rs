//! The pilot shell's status document: after every turn it publishes the
//! core's view with the link's status, the supervisor's trips and the last
//! camera sample, on the `watch` that `GET /status`, the page and the
//! transports read.
//!
//! It must not decide anything: an e-stop on the direct path's line
//! (`POST /stop`) but not yet taken by the core is shown as one, and that is
//! the only thing it adds to the core's view.

use std::time::Instant;

use super::Pilot;
use crate::daemon::status_view;
use crate::link::LinkStatus;

impl Pilot {
    pub(super) fn publish(&self) {
        let link: LinkStatus = self.parts.link.status().borrow().clone();
        let now = Instant::now();
        let supervisor = self.safety.status(self.books(now));
        let safety_trips: u64 = supervisor.trips.values().sum();
        let core = self.core.view(now);
        // An e-stop taken by the direct path (`POST /stop`) but not yet by the core
        // is shown as one: the status never goes back to `seeking` in between.
        let latched = (supervisor.estop || self.parts.estop.is_tripped()) && !core.estop;
        let view = status_view::PilotView {
            core: if latched {
                crate::pilot::CoreView {
                    state: crate::control::MissionState::Estop,
                    estop: true,
                    ..core
                }
            } else {
                core
            },
            link: &link,
            safety_trips,
            sample: self.last_sample.as_deref(),
            port: &self.port,
            tank: self.tank,
            started: self.epoch,
            camera_timeout: self.camera_timeout,
        };
        self.parts
            .status
            .send_replace(status_view::snapshot(&view, now));
    }
}
