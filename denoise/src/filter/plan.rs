//! The frame plan: everything the filter decides once per (padded) frame size, so that no
//! kernel is chosen inside a loop. Per translation the volume transform (planned with the frame
//! position of the translated tile grid) and the assembly and aggregation kernels of its
//! volume ([`VolumePath`]); the block matchers (which choose their own path, direct or FFT, and
//! their CPU kernels when they are planned).

use std::sync::Arc;

use tetrad_bases::{Basis, VolumeShape, VolumeTransform};

use super::assembly::Grid;
use crate::DenoiseError;
use crate::config::DenoiseConfig;
use crate::matching::Matcher;

/// The assembly and aggregation kernels of one translation's group volume.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum VolumePath {
    /// 8×8 blocks, 16 per group, and a transform that starts by a Haar step along depth: that
    /// step is done while assembling, and its inverse while aggregating.
    DepthHaar8x16,
    /// 8×8 blocks, 16 per group: the fixed-size kernels.
    Fixed8x16,
    /// Any other geometry: the kernels with run-time sizes and a block index.
    Generic,
}

impl VolumePath {
    fn choose(grid: Grid, transform: &dyn VolumeTransform) -> Self {
        match (grid.fixed(), transform.leading_depth_haar()) {
            (true, true) => VolumePath::DepthHaar8x16,
            (true, false) => VolumePath::Fixed8x16,
            (false, _) => VolumePath::Generic,
        }
    }

    /// Whether the fixed-size kernels run (they read the frame extended for blocks).
    pub(crate) fn fixed(self) -> bool {
        self != VolumePath::Generic
    }
}

/// One translation of the plan.
#[derive(Debug)]
pub(crate) struct TranslationPlan {
    /// The translation in pixels (rows and cols).
    pub(crate) shift: usize,
    /// The volume transform, planned at the translated tile grid's position.
    pub(crate) transform: Arc<dyn VolumeTransform>,
    /// The kernels of the volume.
    pub(crate) path: VolumePath,
}

/// Everything that depends only on the (padded) frame size.
#[derive(Debug)]
pub(crate) struct FramePlan {
    /// The geometry of the padded frame and its group volumes.
    pub(crate) grid: Grid,
    /// The config's translations, in order.
    pub(crate) translations: Vec<TranslationPlan>,
    pub(crate) matcher: Matcher,
    /// With spatio-temporal groups (`temporal`): the matcher of the `group_size − P·L` spatial
    /// matches of the current frame.
    pub(crate) temporal_matcher: Option<Matcher>,
}

impl FramePlan {
    /// The plan of an `h × w` padded frame.
    pub(crate) fn new(
        config: &DenoiseConfig,
        basis: &dyn Basis,
        (h, w): (usize, usize),
    ) -> Result<Self, DenoiseError> {
        let grid = Grid {
            h,
            w,
            n: config.block,
            k: config.group_size,
        };
        let shape = VolumeShape {
            depth: config.group_size,
            rows: h,
            cols: w,
        };
        let translations = config
            .translation_pixels()
            .into_iter()
            .map(|t| {
                let transform = basis.plan_at(shape, (t % h, t % w))?;
                let path = VolumePath::choose(grid, transform.as_ref());
                Ok(TranslationPlan {
                    shift: t,
                    transform,
                    path,
                })
            })
            .collect::<Result<Vec<_>, DenoiseError>>()?;
        let matcher = Matcher::new(
            h,
            w,
            config.block,
            config.group_size,
            config.search_window,
            config.matching,
        );
        let temporal_matcher = config.loop_config().filter(|c| c.temporal > 0).map(|c| {
            Matcher::new(
                h,
                w,
                config.block,
                c.spatial_matches(config.group_size),
                config.search_window,
                config.matching,
            )
        });
        Ok(FramePlan {
            grid,
            translations,
            matcher,
            temporal_matcher,
        })
    }
}
