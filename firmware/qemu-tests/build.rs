//! Links the QEMU test image with cortex-m-rt's `link.x` and this crate's
//! `memory.x`, only when building for a bare-metal target; the host build of the
//! (empty) binary needs neither. The logic is shared:
//! `brittlestar_firmware_common::build`.

use brittlestar_firmware_common::build::{link_image, BuildError, Image};

fn main() -> Result<(), BuildError> {
    link_image(&Image {
        name: "brittlestar-qemu-tests",
        feature: None,
        map: false,
    })
}
