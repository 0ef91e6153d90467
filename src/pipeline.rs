//! The operations the CLI and the server share: decode → enhance → depth → refine → encode.
//!
//! [`Services`] bundles what every operation needs: the bounded CPU pool (all decode,
//! enhancement, prior, refinement and encoding work runs there, never on an async reactor
//! thread), the model registry, the decoder limits, the queue timeout and the default model.
//! Its async methods return [`crate::error::Error`], whose kind maps to the HTTP status.
//!
//! - [`Services::enhance`]: image bytes → enhanced, encoded image ([`Encoded`]).
//! - [`Services::predict`] / [`Services::predict_image`]: image → [`Prediction`] (the map,
//!   its model, convention, png16 scale, min/max, size and [`Timings`]).
//! - [`Services::depth`]: [`Services::predict`] + encoding ([`DepthResponse`]).
//!
//! Depth, step by step ([`DepthOptions`]):
//! 1. enhancement (`enhance`, default `fusion`; `none` skips it);
//! 2. the model: `prior` is the native domain projection at the input resolution; any other
//!    name is looked up in the registry (unknown → 404, failed to load → 503): the image is
//!    resized to the model's input size, laid out in its input space, and run on its session
//!    pool;
//! 3. refinement (`refine`, default `guided`: radius 4, eps 0.01) at the model's native
//!    resolution, guide = the `I` channel of the image the model saw, resized to that
//!    resolution;
//! 4. bilinear resize to `size=input` (default, the uploaded image's size) or leave it at
//!    `size=model` (the model's native output size; for the native prior that *is* the input
//!    resolution, so both sizes agree).
//!
//! The png16 scale ([`DepthInfo::range_max`]) is the upper end of the model manifest's
//! `value_range`; for the native prior it is [`crate::depth::prior::VALUE_MAX`] = 1.0.
//!
//! Every submission to a pool gets its own deadline `now + queue_timeout`: a job that waited
//! longer is answered `Timeout` (504) without running. [`Timings::queue`] is the total time the
//! request's jobs waited in queues (CPU pool and session pool).

use crate::codec::{self, DecodeLimits, DepthFormat, ImageFormat};
use crate::depth::guided::{GuidedParams, guided_filter};
use crate::depth::resize::resize_map;
use crate::depth::rmi::prepare_input;
use crate::depth::{Convention, DepthMap, prior};
use crate::engine::{PoolConfig, Registry, RegistryOptions, SessionPool};
use crate::enhance::{EnhanceParams, Method};
use crate::error::{Error, ErrorKind, Result};
use bytes::Bytes;
use image::RgbImage;
use std::fmt;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

pub use crate::engine::CpuPool;

/// Name of the native prior backend (always available, needs no weights).
pub const PRIOR: &str = "prior";

/// Refinement of the model's map.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    utoipa::ToSchema,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::Display,
    strum::VariantNames,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase", parse_err_ty = Error, parse_err_fn = unknown_refine)]
pub enum Refine {
    /// Guided filter with the `I` channel as guide (default).
    #[default]
    Guided,
    /// The model's map as it is.
    None,
    /// The UDepth authors' refinement: a guided filter whose guide is an uploaded 8-bit
    /// salient-object mask, `GF(mask, 255·d/max d, r, eps)·max d/255` (`crate::depth::mask_guided`).
    Mask,
}

impl Refine {
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// The guided filter's defaults for this refinement: radius 4 and eps 0.01 on the [0, 1]
    /// luma guide (`guided`); radius 4 and eps 0.2 on the 0–255 mask (`mask`, the authors'
    /// `gf(mask, depth, 4, 0.2)`). `gf_radius`/`gf_eps` override them.
    pub fn default_params(self) -> GuidedParams {
        match self {
            Refine::Mask => GuidedParams {
                radius: crate::depth::mask_guided::DEFAULT_RADIUS,
                eps: crate::depth::mask_guided::DEFAULT_EPS,
            },
            Refine::Guided | Refine::None => GuidedParams::default(),
        }
    }

    /// The one rule of the guide mask: given exactly when `refine=mask` (400 otherwise, naming
    /// `part`, the mask's name where it was sent). Handlers call it before decoding a mask.
    pub fn check_mask_given(self, given: bool, part: &str) -> Result<()> {
        match (self, given) {
            (Refine::Mask, false) => Err(Error::bad_parameter(NEEDS_MASK)),
            (Refine::Guided | Refine::None, true) => Err(Error::bad_parameter(format!(
                "a '{part}' part applies only with refine=mask"
            ))),
            _ => Ok(()),
        }
    }

    /// `default_params` with the overrides a request gave.
    pub fn params(self, radius: Option<u32>, eps: Option<f32>) -> GuidedParams {
        let d = self.default_params();
        GuidedParams {
            radius: radius.unwrap_or(d.radius),
            eps: eps.unwrap_or(d.eps),
        }
    }
}

/// What `refine=mask` says when it has no mask.
pub const NEEDS_MASK: &str = "refine=mask needs a 'mask': an 8-bit salient-object mask of the frame \
     (multipart part 'mask' on /depth, 'refine_mask' on /evaluate; --mask / --masks on the CLI)";

fn unknown_refine(s: &str) -> Error {
    Error::bad_parameter(format!(
        "unknown refine '{s}' (expected {})",
        crate::names::or_list::<Refine>()
    ))
}

/// Size of the returned map.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    utoipa::ToSchema,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::Display,
    strum::VariantNames,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase", parse_err_ty = Error, parse_err_fn = unknown_size)]
pub enum OutputSize {
    /// The uploaded image's size (default).
    #[default]
    Input,
    /// The model's native output size (the input size for the native prior).
    Model,
}

impl OutputSize {
    pub fn name(self) -> &'static str {
        self.into()
    }
}

fn unknown_size(s: &str) -> Error {
    Error::bad_parameter(format!(
        "unknown size '{s}' (expected {})",
        crate::names::or_list::<OutputSize>()
    ))
}

/// Options of a depth request (SPEC §2, §4 `/depth` query).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DepthOptions {
    /// Model name; `None` = the configured default model, `prior` when none is configured.
    pub model: Option<String>,
    /// Enhancement applied before the model (`method = None` skips it; default `fusion`).
    pub enhance: EnhanceParams,
    /// Refinement (default guided).
    pub refine: Refine,
    /// Guided filter parameters (`gf_radius` 4, `gf_eps` 0.01; 0.2 with `refine=mask`, see
    /// [`Refine::default_params`]).
    pub guided: GuidedParams,
    /// Output size (default input).
    pub size: OutputSize,
    /// The guide of `refine=mask`, decoded ([`crate::codec::decode_guide_mask`]) at the size it
    /// was sent; resized to the map's native resolution when they differ.
    pub mask: Option<Arc<image::GrayImage>>,
}

impl DepthOptions {
    /// Check every parameter (400 on failure) before any work is queued.
    pub fn validate(&self) -> Result<()> {
        self.enhance.validate()?;
        if self.enhance.method == Method::Seathru {
            return Err(Error::bad_parameter(
                "enhance=seathru needs a range and is not a pre-enhancement for depth; \
                 use POST /enhance?method=seathru with a depth map, points or range_min/range_max",
            ));
        }
        if self.refine != Refine::None {
            self.guided.validate()?;
        }
        if let Some(m) = &self.model
            && m.trim().is_empty()
        {
            return Err(Error::bad_parameter("model name must not be empty"));
        }
        Ok(())
    }
}

impl DepthOptions {
    /// A mask exactly when `refine=mask` (400 otherwise): checked once the request's parts
    /// are read, and again where the map is refined.
    pub fn check_mask(&self) -> Result<()> {
        self.refine.check_mask_given(self.mask.is_some(), "mask")
    }
}

/// Where the time of one request went. Stages a request did not have are zero.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Timings {
    /// Image bytes → RGB.
    pub decode: Duration,
    /// Enhancement before the model.
    pub enhance: Duration,
    /// Model input preparation (resize + RMI/RGB planes; zero for the native prior).
    pub preprocess: Duration,
    /// Total wait in queues (CPU pool and session pool).
    pub queue: Duration,
    /// The model itself (the native prior, or the ONNX session run).
    pub infer: Duration,
    /// Refinement and the final resize.
    pub postprocess: Duration,
    /// Map or image → bytes.
    pub encode: Duration,
}

impl Timings {
    /// Every stage by name, in pipeline order (`Server-Timing` entries).
    pub fn entries(&self) -> [(&'static str, Duration); 7] {
        [
            ("decode", self.decode),
            ("enhance", self.enhance),
            ("preprocess", self.preprocess),
            ("queue", self.queue),
            ("infer", self.infer),
            ("postprocess", self.postprocess),
            ("encode", self.encode),
        ]
    }

    /// Sum of every stage.
    pub fn total(&self) -> Duration {
        self.entries().iter().map(|(_, d)| *d).sum()
    }
}

/// What a depth map is, besides its values.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DepthInfo {
    /// The model that produced it (`prior` for the native backend).
    pub model: String,
    /// What the values mean.
    pub convention: Convention,
    /// The png16 scale: `u16 = round(clamp(d / range_max, 0, 1)·65535)` (`X-Depth-Scale`).
    pub range_max: f32,
    /// Smallest finite value of the returned map (`X-Depth-Min`).
    pub min: f32,
    /// Largest finite value of the returned map (`X-Depth-Max`).
    pub max: f32,
    /// Size of the returned map.
    pub width: u32,
    pub height: u32,
    /// Size of the uploaded image.
    pub input_width: u32,
    pub input_height: u32,
    /// Native output size of the model.
    pub model_width: u32,
    pub model_height: u32,
    /// Enhancement applied before the model.
    pub enhance: Method,
    /// Refinement applied.
    pub refine: Refine,
    /// `refine=mask` with a mask of another size: the mask's own size (it was resized to the
    /// model's native resolution, `X-Mask-Resized-From`).
    pub mask_resized_from: Option<[u32; 2]>,
}

impl DepthInfo {
    /// The description the encoders write into the file: convention, model, enhancement,
    /// refinement, and the png16 scale (full scale `range_max` for relative maps, millimetres
    /// for metric ones), with the map's min and max (so the colour map need not find them
    /// again).
    pub fn meta(&self) -> codec::DepthMeta {
        let png16 = match self.convention {
            Convention::InverseRelative => codec::Png16Scale::FullScale(self.range_max),
            Convention::Metric => codec::Png16Scale::PerCount(codec::METRIC_PNG16_METRES_PER_COUNT),
        };
        codec::DepthMeta {
            convention: self.convention,
            model: self.model.clone(),
            enhance: Some(self.enhance.name().to_string()),
            refine: Some(self.refine.name().to_string()),
            png16,
            finite_range: Some((self.min, self.max)),
        }
    }
}

/// A depth map with its description and timings.
#[derive(Debug, Clone)]
pub struct Prediction {
    pub map: DepthMap,
    pub info: DepthInfo,
    pub timings: Timings,
}

/// An encoded depth map.
#[derive(Debug, Clone)]
pub struct DepthResponse {
    pub bytes: Vec<u8>,
    pub format: DepthFormat,
    pub content_type: &'static str,
    pub info: DepthInfo,
    pub timings: Timings,
}

/// An encoded, enhanced image.
#[derive(Debug, Clone)]
pub struct Encoded {
    pub bytes: Vec<u8>,
    pub format: ImageFormat,
    pub content_type: &'static str,
    pub width: u32,
    pub height: u32,
    pub timings: Timings,
}

/// Everything the shared operations need; cheap to clone (shared pools).
#[derive(Clone)]
pub struct Services {
    cpu: Arc<CpuPool>,
    models: Arc<Registry>,
    limits: DecodeLimits,
    queue_timeout: Duration,
    default_model: Option<String>,
}

impl fmt::Debug for Services {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Services")
            .field("cpu", &self.cpu)
            .field("models", &self.models)
            .field("limits", &self.limits)
            .field("queue_timeout", &self.queue_timeout)
            .field("default_model", &self.default_model)
            .finish()
    }
}

impl Services {
    /// Assemble from parts, with no ONNX models (add them with [`Services::with_models`]).
    pub fn new(
        cpu: Arc<CpuPool>,
        limits: DecodeLimits,
        queue_timeout: Duration,
        default_model: Option<String>,
    ) -> Services {
        Services {
            cpu,
            models: Arc::new(Registry::empty()),
            limits,
            queue_timeout,
            default_model,
        }
    }

    /// The same services serving the ONNX models of `models`.
    pub fn with_models(mut self, models: Arc<Registry>) -> Services {
        self.models = models;
        self
    }

    /// The server's services from its configuration: a CPU pool of `workers` threads with
    /// `queue_capacity`, every model of `--models` plus the embedded `prior-onnx` (when ONNX
    /// Runtime loads; a model that fails is reported by the registry, it does not fail this),
    /// decoder limits from `--max-pixels`, the queue timeout and the default model.
    ///
    /// Errors: the CPU pool's threads cannot start (500), or `--default-model` names a model
    /// that is neither `prior` nor configured (404).
    pub fn from_config(cfg: &crate::config::ServeConfig) -> Result<Services> {
        let sizing = cfg.resolved();
        let cpu = CpuPool::new("cpu", sizing.workers, cfg.queue_capacity)?;
        let options = RegistryOptions {
            pool: PoolConfig::from_serve(cfg),
            embedded_prior: true,
        };
        let models = Registry::load(&cfg.models, &options);
        let limits = DecodeLimits {
            max_pixels: cfg.max_pixels,
            ..DecodeLimits::default()
        };
        let services = Services::new(
            Arc::new(cpu),
            limits,
            Duration::from_millis(cfg.queue_timeout_ms),
            cfg.default_model.clone(),
        )
        .with_models(Arc::new(models));
        if let Some(name) = &cfg.default_model
            && name != PRIOR
            && services.models.status(name).is_none()
        {
            return Err(Error::new(
                ErrorKind::NotFound,
                format!(
                    "--default-model {name:?} is neither {PRIOR:?} nor a configured model \
                     (configured: {})",
                    services.models.names().join(", ")
                ),
            ));
        }
        Ok(services)
    }

    /// For one-shot use (CLI, tests, benches): a CPU pool of `workers` threads, the ONNX
    /// models in `models` (manifest files or folders; the name [`EMBEDDED_PRIOR`] stands for
    /// the embedded `models/prior`; none = the native prior only), default decoder limits and
    /// a queue timeout of ten minutes (nothing else competes for the pools). A model that fails
    /// to load is reported when a request names it (503), as in the server.
    pub fn local(workers: usize, models: &[PathBuf], pool: PoolConfig) -> Result<Services> {
        let cpu = CpuPool::new("cpu", workers.max(1), 64)?;
        let embedded = models.iter().any(|p| p.as_os_str() == EMBEDDED_PRIOR);
        let paths: Vec<PathBuf> = models
            .iter()
            .filter(|p| p.as_os_str() != EMBEDDED_PRIOR)
            .cloned()
            .collect();
        let services = Services::new(
            Arc::new(cpu),
            DecodeLimits::default(),
            Duration::from_secs(600),
            None,
        );
        if paths.is_empty() && !embedded {
            return Ok(services);
        }
        let registry = Registry::load(
            &paths,
            &RegistryOptions {
                pool,
                embedded_prior: embedded,
            },
        );
        Ok(services.with_models(Arc::new(registry)))
    }

    /// The CPU pool (for the server's draining and metrics).
    pub fn cpu(&self) -> &Arc<CpuPool> {
        &self.cpu
    }

    /// The ONNX models (for `/models`, `/readyz` and draining).
    pub fn models(&self) -> &Arc<Registry> {
        &self.models
    }

    /// The decoder limits.
    pub fn limits(&self) -> &DecodeLimits {
        &self.limits
    }

    /// How long a job may wait in a queue before it is answered `Timeout`.
    pub fn queue_timeout(&self) -> Duration {
        self.queue_timeout
    }

    /// The model a request without `model` gets.
    pub fn default_model(&self) -> &str {
        self.default_model.as_deref().unwrap_or(PRIOR)
    }

    fn deadline(&self) -> Instant {
        Instant::now() + self.queue_timeout
    }

    /// Run `f` on the CPU pool under the queue timeout; returns its value and how long it
    /// waited in the queue.
    pub async fn on_cpu<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> Result<T> + Send + 'static,
    ) -> Result<(T, Duration)> {
        let submitted = Instant::now();
        let (value, waited) = self
            .cpu
            .run(self.deadline(), move || {
                let waited = submitted.elapsed();
                f().map(|v| (v, waited))
            })
            .await??;
        Ok((value, waited))
    }

    /// Decode a `refine=mask` guide on the CPU pool under the service's limits (415/422 for
    /// a file that is not an 8-bit mask, see [`codec::decode_guide_mask`]).
    pub async fn decode_guide_mask(&self, bytes: Bytes) -> Result<Arc<image::GrayImage>> {
        let limits = self.limits;
        let (mask, _) = self
            .on_cpu(move || {
                codec::decode_guide_mask(&bytes, &limits)
                    .map(Arc::new)
                    .map_err(|e| {
                        let e = Error::from(e);
                        Error::new(e.kind, format!("mask: {}", e.detail))
                    })
            })
            .await?;
        Ok(mask)
    }

    /// Decode image bytes on the CPU pool under the configured limits.
    pub async fn decode(&self, bytes: Bytes) -> Result<(RgbImage, Timings)> {
        let limits = self.limits;
        let ((img, decode), queue) = self
            .on_cpu(move || {
                let t = Instant::now();
                let img = codec::decode_rgb8(&bytes, &limits)?;
                Ok((img, t.elapsed()))
            })
            .await?;
        Ok((
            img,
            Timings {
                decode,
                queue,
                ..Timings::default()
            },
        ))
    }

    /// `POST /enhance`: decode → enhance → encode, all in one CPU-pool job.
    pub async fn enhance(
        &self,
        bytes: Bytes,
        params: EnhanceParams,
        format: ImageFormat,
    ) -> Result<Encoded> {
        params.validate()?;
        let (out, ()) = self
            .image_job(bytes, format, move |img, timings| {
                let t = Instant::now();
                let img = enhance_image(img, &params)?;
                timings.enhance = t.elapsed();
                Ok((img, ()))
            })
            .await?;
        Ok(out)
    }

    /// Enhance an already decoded frame (a live source's frames come decoded from ffmpeg):
    /// one CPU-pool job, as `POST /enhance` without the codecs.
    pub async fn enhance_decoded(
        &self,
        img: Arc<RgbImage>,
        params: EnhanceParams,
    ) -> Result<(RgbImage, Timings)> {
        params.validate()?;
        let (out, queue) = self
            .on_cpu(move || {
                let t = Instant::now();
                let img = Arc::unwrap_or_clone(img);
                let out = enhance_image(img, &params)?;
                Ok((out, t.elapsed()))
            })
            .await?;
        let (img, enhance) = out;
        Ok((
            img,
            Timings {
                enhance,
                queue,
                ..Timings::default()
            },
        ))
    }

    /// `POST /enhance?method=seathru`: decode → range map → fit → apply → encode, one CPU-pool
    /// job (SPEC §8, [`crate::restore`]).
    pub async fn restore(
        &self,
        bytes: Bytes,
        range: crate::restore::RangeInput,
        format: ImageFormat,
        cache: Option<Arc<crate::restore::FitCache>>,
    ) -> Result<(Encoded, RestoreFit)> {
        let limits = self.limits;
        self.image_job(bytes, format, move |img, timings| {
            let r = crate::restore::restore_with(&img, &range, &limits, cache.as_deref())?;
            timings.preprocess = r.range_time;
            timings.enhance = r.fit_time + r.apply_time;
            let fit = RestoreFit {
                source: r.range.source,
                json: r.fit_json().to_string(),
            };
            Ok((r.image, fit))
        })
        .await
    }

    /// One CPU-pool job: decode `bytes`, turn the image into another with `work` (which
    /// records its stages in the timings and may return a value beside it), encode it.
    async fn image_job<T: Send + 'static>(
        &self,
        bytes: Bytes,
        format: ImageFormat,
        work: impl FnOnce(RgbImage, &mut Timings) -> Result<(RgbImage, T)> + Send + 'static,
    ) -> Result<(Encoded, T)> {
        let limits = self.limits;
        let ((out, extra, mut timings), queue) = self
            .on_cpu(move || {
                let mut timings = Timings::default();
                let t = Instant::now();
                let img = codec::decode_rgb8(&bytes, &limits)?;
                timings.decode = t.elapsed();
                let (img, extra) = work(img, &mut timings)?;
                let t = Instant::now();
                let bytes = codec::encode_image(&img, format)?;
                timings.encode = t.elapsed();
                Ok(((bytes, img.width(), img.height()), extra, timings))
            })
            .await?;
        timings.queue = queue;
        let (bytes, width, height) = out;
        Ok((
            Encoded {
                bytes,
                format,
                content_type: format.content_type(),
                width,
                height,
                timings,
            },
            extra,
        ))
    }

    /// Decode image bytes and predict their depth.
    pub async fn predict(&self, bytes: Bytes, opts: &DepthOptions) -> Result<Prediction> {
        opts.validate()?;
        opts.check_mask()?;
        let model = self.resolve_model(opts)?;
        let (img, decoded) = self.decode(bytes).await?;
        let mut p = self.predict_resolved(Arc::new(img), opts, model).await?;
        p.timings.decode = decoded.decode;
        p.timings.queue += decoded.queue;
        Ok(p)
    }

    /// Predict the depth of an already decoded image (e.g. `/evaluate`'s `compare`, which runs
    /// several enhancements on one upload).
    pub async fn predict_image(
        &self,
        img: Arc<RgbImage>,
        opts: &DepthOptions,
    ) -> Result<Prediction> {
        opts.validate()?;
        opts.check_mask()?;
        let model = self.resolve_model(opts)?;
        self.predict_resolved(img, opts, model).await
    }

    /// `POST /depth`: decode → predict → encode.
    pub async fn depth(
        &self,
        bytes: Bytes,
        opts: &DepthOptions,
        format: DepthFormat,
    ) -> Result<DepthResponse> {
        opts.validate()?;
        opts.check_mask()?;
        if let Model::Prior = self.resolve_model(opts)? {
            return self.depth_native(bytes, opts, format).await;
        }
        let p = self.predict(bytes, opts).await?;
        let Prediction {
            map,
            info,
            mut timings,
        } = p;
        let meta = info.meta();
        let ((bytes, encode), queue) = self
            .on_cpu(move || {
                let t = Instant::now();
                let bytes = codec::encode_depth(&map, format, &meta)?;
                Ok((bytes, t.elapsed()))
            })
            .await?;
        timings.encode = encode;
        timings.queue += queue;
        Ok(DepthResponse {
            bytes,
            format,
            content_type: format.content_type(),
            info,
            timings,
        })
    }

    /// `POST /depth` with the native prior: decode → prior → encode as ONE CPU-pool job, so a
    /// request admitted to the queue is never refused half-way by a later stage under overload
    /// (the ONNX path has to leave the CPU pool for the session pool and cannot do this).
    async fn depth_native(
        &self,
        bytes: Bytes,
        opts: &DepthOptions,
        format: DepthFormat,
    ) -> Result<DepthResponse> {
        let limits = self.limits;
        let opts = opts.clone();
        let ((bytes, info, mut timings), queue) = self
            .on_cpu(move || {
                let t = Instant::now();
                let img = codec::decode_rgb8(&bytes, &limits)?;
                let decode = t.elapsed();
                let Prediction {
                    map,
                    info,
                    mut timings,
                } = native_prior(&img, &opts)?;
                timings.decode = decode;
                let t = Instant::now();
                let bytes = codec::encode_depth(&map, format, &info.meta())?;
                timings.encode = t.elapsed();
                Ok((bytes, info, timings))
            })
            .await?;
        timings.queue += queue;
        Ok(DepthResponse {
            bytes,
            format,
            content_type: format.content_type(),
            info,
            timings,
        })
    }

    /// The model a request names: the native prior, or a ready pool of the registry
    /// (unknown → `NotFound`, failed to load → `Unavailable`).
    fn resolve_model(&self, opts: &DepthOptions) -> Result<Model> {
        let name = opts.model.as_deref().unwrap_or(self.default_model());
        if name == PRIOR {
            return Ok(Model::Prior);
        }
        Ok(Model::Onnx(self.models.get(name)?))
    }

    async fn predict_resolved(
        &self,
        img: Arc<RgbImage>,
        opts: &DepthOptions,
        model: Model,
    ) -> Result<Prediction> {
        match model {
            Model::Prior => {
                let opts = opts.clone();
                let (mut p, queue) = self.on_cpu(move || native_prior(&img, &opts)).await?;
                p.timings.queue += queue;
                Ok(p)
            }
            Model::Onnx(pool) => self.predict_onnx(img, opts, pool).await,
        }
    }

    /// CPU job (enhance, model input, guide) → session pool → CPU job (refine, resize).
    async fn predict_onnx(
        &self,
        img: Arc<RgbImage>,
        opts: &DepthOptions,
        pool: Arc<SessionPool>,
    ) -> Result<Prediction> {
        let m = pool.manifest();
        let name = m.name.clone();
        let space = m.input_space;
        let [in_w, in_h] = m.input_size;
        let [out_w, out_h] = m.output_size;
        let convention = m.convention;
        let range_max = m.value_range[1];
        let input_size = (img.width(), img.height());
        let mut timings = Timings::default();

        let params = opts.enhance;
        let refine = opts.refine;
        let ((planes, guide, enhance, preprocess), queue) = self
            .on_cpu(move || {
                let t = Instant::now();
                let enhanced;
                let seen: &RgbImage = if params.method == Method::None {
                    &img
                } else {
                    enhanced = crate::enhance::enhance(&img, &params)?;
                    &enhanced
                };
                let enhance = t.elapsed();
                let t = Instant::now();
                let input = prepare_input(seen, space, in_w, in_h)?;
                // The guide: I of the image the model saw, at the model's output resolution.
                let guide = match refine {
                    Refine::Guided => Some(resize_map(&input.luma(), out_w, out_h)?),
                    Refine::None | Refine::Mask => None,
                };
                Ok((input.data, guide, enhance, t.elapsed()))
            })
            .await?;
        timings.enhance = enhance;
        timings.preprocess = preprocess;
        timings.queue += queue;

        let inference = pool.infer(planes, self.deadline()).await?;
        timings.queue += inference.queue_wait;
        timings.infer = inference.run_time;
        let expected = out_w as usize * out_h as usize;
        if inference.output.len() != expected {
            return Err(Error::internal(format!(
                "model '{name}' returned {} values, expected {out_w}×{out_h}",
                inference.output.len()
            )));
        }

        let opts = opts.clone();
        let ((map, info, postprocess), queue) = self
            .on_cpu(move || {
                let t = Instant::now();
                let raw = DepthMap::new(out_w, out_h, inference.output);
                let (map, mask_from) = match (opts.refine, guide) {
                    (Refine::Guided, Some(guide)) => {
                        (guided_filter(&guide, &raw, opts.guided)?, None)
                    }
                    (Refine::Mask, _) => mask_refine(&raw, &opts)?,
                    _ => (raw, None),
                };
                let map = to_output_size(map, opts.size, input_size)?;
                let mut info = describe(
                    &map,
                    name,
                    convention,
                    range_max,
                    input_size,
                    (out_w, out_h),
                    &opts,
                )?;
                info.mask_resized_from = mask_from;
                Ok((map, info, t.elapsed()))
            })
            .await?;
        timings.postprocess = postprocess;
        timings.queue += queue;
        Ok(Prediction { map, info, timings })
    }
}

/// How `Services::local` names the embedded ONNX prior among model paths.
pub const EMBEDDED_PRIOR: &str = crate::engine::registry::EMBEDDED_PRIOR_NAME;

/// A resolved model.
enum Model {
    /// The native domain projection.
    Prior,
    /// An ONNX model's session pool.
    Onnx(Arc<SessionPool>),
}

fn enhance_image(img: RgbImage, params: &EnhanceParams) -> Result<RgbImage> {
    if params.method == Method::None {
        return Ok(img);
    }
    Ok(crate::enhance::enhance(&img, params)?)
}

/// The whole native-prior path on the calling (CPU-pool) thread: enhance → prior at the
/// input resolution → guided filter with the input's `I` channel. No resize is needed: the
/// prior's native resolution is the input's.
pub(crate) fn native_prior(img: &RgbImage, opts: &DepthOptions) -> Result<Prediction> {
    let mut timings = Timings::default();
    let t = Instant::now();
    let enhanced;
    let seen: &RgbImage = if opts.enhance.method == Method::None {
        img
    } else {
        enhanced = crate::enhance::enhance(img, &opts.enhance)?;
        &enhanced
    };
    timings.enhance = t.elapsed();

    let t = Instant::now();
    let mut mask_from = None;
    let (map, infer) = match opts.refine {
        Refine::Guided => {
            // One pass gives the prior and its guide; the pass counts as the model.
            let (raw, guide) = prior::prior_and_luma(seen);
            let infer = t.elapsed();
            (guided_filter(&guide, &raw, opts.guided)?, infer)
        }
        Refine::None => {
            let raw = prior::prior(seen);
            (raw, t.elapsed())
        }
        Refine::Mask => {
            let raw = prior::prior(seen);
            let infer = t.elapsed();
            let (map, from) = mask_refine(&raw, opts)?;
            mask_from = from;
            (map, infer)
        }
    };
    timings.infer = infer;
    timings.postprocess = t.elapsed() - infer;

    let size = (img.width(), img.height());
    let mut info = describe(
        &map,
        PRIOR.to_string(),
        Convention::InverseRelative,
        prior::VALUE_MAX,
        size,
        size,
        opts,
    )?;
    info.mask_resized_from = mask_from;
    Ok(Prediction { map, info, timings })
}

/// `refine=mask` on a map at its native resolution: the mask, resized to the map by
/// `image`'s triangle (bilinear, area-averaging when shrinking) filter when the sizes differ,
/// guides the authors' filter. Returns the mask's own size when it was resized.
fn mask_refine(raw: &DepthMap, opts: &DepthOptions) -> Result<(DepthMap, Option<[u32; 2]>)> {
    let mask = opts
        .mask
        .as_deref()
        .ok_or_else(|| Error::bad_parameter(NEEDS_MASK))?;
    let (w, h) = (raw.width, raw.height);
    let resized;
    let (guide, from) = if mask.dimensions() == (w, h) {
        (mask, None)
    } else {
        resized = image::imageops::resize(mask, w, h, image::imageops::FilterType::Triangle);
        (&resized, Some([mask.width(), mask.height()]))
    };
    let map = crate::depth::mask_guided::mask_guided_filter(
        guide.as_raw(),
        raw,
        opts.guided.radius,
        opts.guided.eps,
    )?;
    Ok((map, from))
}

/// Bring `map` (at the model's native size) to the requested output size.
fn to_output_size(map: DepthMap, size: OutputSize, input: (u32, u32)) -> Result<DepthMap> {
    match size {
        OutputSize::Model => Ok(map),
        OutputSize::Input if (map.width, map.height) == input => Ok(map),
        OutputSize::Input => Ok(resize_map(&map, input.0, input.1)?),
    }
}

fn describe(
    map: &DepthMap,
    model: String,
    convention: Convention,
    range_max: f32,
    input: (u32, u32),
    native: (u32, u32),
    opts: &DepthOptions,
) -> Result<DepthInfo> {
    let (min, max) = map
        .finite_range()
        .ok_or_else(|| Error::internal(format!("model '{model}' produced no finite value")))?;
    Ok(DepthInfo {
        model,
        convention,
        range_max,
        min,
        max,
        width: map.width,
        height: map.height,
        input_width: input.0,
        input_height: input.1,
        model_width: native.0,
        model_height: native.1,
        enhance: opts.enhance.method,
        refine: opts.refine,
        mask_resized_from: None,
    })
}

/// What a `seathru` answer says about its fit: the range source and the `X-Restore-Fit` JSON.
#[derive(Debug, Clone, PartialEq)]
pub struct RestoreFit {
    pub source: &'static str,
    pub json: String,
}

/// Metric depth (SPEC §7): points, their frame and the method.
#[derive(Debug, Clone, PartialEq)]
pub struct PointsInput {
    /// As parsed; unusable ones are dropped and counted here.
    pub points: Vec<crate::depth::points::Point>,
    /// The frame of the coordinates (`None`: the uploaded image's pixels).
    pub frame: Option<crate::depth::points::Frame>,
    pub method: crate::depth::metric::PointsMethod,
}

/// What happened to the points of a metric request.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PointsReport {
    pub method: crate::depth::metric::PointsMethod,
    /// Points the map rests on (`X-Points-Used`).
    pub used: usize,
    /// Usable points the method rejected as outliers (`X-Points-Rejected`).
    pub rejected: usize,
    /// Points dropped before the method: non-finite, non-positive, out of frame.
    pub dropped: crate::depth::points::Dropped,
    /// `robust`: the weight it gave the relative map's shape.
    pub prior_weight: f64,
    /// Time spent making the metric map from the relative one (guide included).
    #[serde(skip)]
    pub elapsed: Duration,
}

/// The png16 scale of metric maps: 65.535 m ↦ 65535, i.e. exactly 0.001 m (one millimetre)
/// per count, clamped to 0..65.535 m. Fixed, so files from different frames compare.
pub const METRIC_PNG16_RANGE: f32 = 65.535;

/// Turn a relative prediction of `img` into a metric one from `points`: pure CPU work (the
/// server runs it on the pool; the dataset runner calls it on its own threads).
pub fn metric_from_relative(
    img: &RgbImage,
    p: Prediction,
    points: &PointsInput,
) -> Result<(Prediction, PointsReport)> {
    use crate::depth::{metric, points as pts};
    let t = Instant::now();
    let Prediction {
        map,
        mut info,
        mut timings,
    } = p;
    if info.convention != Convention::InverseRelative {
        return Err(Error::bad_parameter(format!(
            "model '{}' already gives {} depth; points apply to relative maps",
            info.model,
            info.convention.name()
        )));
    }
    // Coordinates are in the uploaded image's pixels unless a frame is declared.
    let frame = points.frame.unwrap_or(pts::Frame {
        width: img.width(),
        height: img.height(),
    });
    let (usable, dropped) = pts::to_map(&points.points, Some(frame), map.width, map.height);
    if usable.len() < points.method.min_points() {
        return Err(Error::new(
            ErrorKind::Unprocessable,
            format!(
                "points_method {} needs at least {} usable points, got {} of {} \
                 ({} non-finite, {} with depth ≤ 0, {} outside the {} frame)",
                points.method,
                points.method.min_points(),
                usable.len(),
                points.points.len(),
                dropped.non_finite,
                dropped.non_positive,
                dropped.out_of_frame,
                frame,
            ),
        ));
    }
    let guide = crate::depth::rmi::luma_map(img);
    let guide = if (guide.width, guide.height) == (map.width, map.height) {
        guide
    } else {
        resize_map(&guide, map.width, map.height)?
    };
    let out = metric::metric_depth(&map, &guide, &usable, points.method)?;
    let (min, max) = out
        .map
        .finite_range()
        .ok_or_else(|| Error::internal("the metric map has no finite value"))?;
    info.convention = Convention::Metric;
    info.range_max = METRIC_PNG16_RANGE;
    info.min = min;
    info.max = max;
    let elapsed = t.elapsed();
    timings.postprocess += elapsed;
    Ok((
        Prediction {
            map: out.map,
            info,
            timings,
        },
        PointsReport {
            method: points.method,
            used: out.used,
            rejected: out.rejected,
            dropped,
            prior_weight: out.prior_weight,
            elapsed,
        },
    ))
}

impl Services {
    /// Predict the relative map of a decoded image, then make it metric from `points`.
    pub async fn predict_metric_image(
        &self,
        img: Arc<RgbImage>,
        opts: &DepthOptions,
        points: &PointsInput,
    ) -> Result<(Prediction, PointsReport)> {
        let p = self.predict_image(img.clone(), opts).await?;
        let points = points.clone();
        let ((p, report), queue) = self
            .on_cpu(move || metric_from_relative(&img, p, &points))
            .await?;
        let mut p = p;
        p.timings.queue += queue;
        Ok((p, report))
    }

    /// `POST /depth` with points: decode → predict → metric → encode (metres; png16 at
    /// [`METRIC_PNG16_RANGE`]).
    pub async fn depth_metric(
        &self,
        bytes: Bytes,
        opts: &DepthOptions,
        points: &PointsInput,
        format: DepthFormat,
    ) -> Result<(DepthResponse, PointsReport)> {
        opts.validate()?;
        opts.check_mask()?;
        self.resolve_model(opts)?;
        let (img, decoded) = self.decode(bytes).await?;
        let (p, report) = self
            .predict_metric_image(Arc::new(img), opts, points)
            .await?;
        let Prediction {
            map,
            info,
            mut timings,
        } = p;
        timings.decode = decoded.decode;
        timings.queue += decoded.queue;
        let meta = info.meta();
        let ((bytes, encode), queue) = self
            .on_cpu(move || {
                let t = Instant::now();
                let bytes = codec::encode_depth(&map, format, &meta)?;
                Ok((bytes, t.elapsed()))
            })
            .await?;
        timings.encode = encode;
        timings.queue += queue;
        Ok((
            DepthResponse {
                bytes,
                format,
                content_type: format.content_type(),
                info,
                timings,
            },
            report,
        ))
    }
}
