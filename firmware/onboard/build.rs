//! Linker set-up for the nRF52832 image (`memory.x`, cortex-m-rt's `-Tlink.x`, a
//! linker map), only when building for the chip with the `chip` feature; host
//! builds see no linker script. The logic is shared: `brittlestar_firmware_common::build`.

use brittlestar_firmware_common::build::{link_image, BuildError, Image};

fn main() -> Result<(), BuildError> {
    link_image(&Image {
        name: "brittlestar-onboard",
        feature: Some("chip"),
        map: true,
    })
}
