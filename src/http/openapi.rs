//! The OpenAPI 3.1 document of the HTTP API: every route and schema gathered from
//! the handlers' annotations ([`ApiDoc`]), what the guard, the token layers and the
//! connection limit add to every operation ([`GuardResponses`]), the bounds of goals
//! and resets written in from the daemon's tank ([`openapi_for`]), and the security
//! made to say what this daemon's token settings require ([`apply_auth`]). It
//! describes the API; it must not serve or check a request (the parent does).

use super::*;

#[derive(OpenApi)]
#[openapi(
    info(
        title = "brittlestar",
        description = "Closed-loop testbed of the PATRICK brittle-star robot. Mutating \
                       endpoints need `Authorization: Bearer <token>` when a token is configured (reads \
                       too with `read_requires_token`). Every request's Host must be an allowed \
                       host (else 421); mutating requests from another origin get 403; a \
                       Content-Length above the body cap gets 413 at once; at the connection \
                       limit only POST /stop and GET /status are served (others get 503)."
    ),
    paths(
        get_status,
        goals::put_goal,
        goals::get_goal,
        goals::get_goals,
        goals::put_mission,
        goals::delete_mission,
        delete_goal,
        post_stop,
        post_resume,
        get_primitives,
        post_run_primitive,
        post_calibrate,
        get_frame,
        get_metrics,
        get_healthz,
        get_readyz,
        get_openapi,
        crate::web::index,
        crate::web::asset,
        crate::web::events_doc,
        lab::get_planner,
        lab::put_planner,
        lab::get_experiment,
        lab::put_experiment,
        lab::post_experiment_ready,
        lab::post_sim_reset,
        fleet::get_rigs,
        fleet::put_rig_goal,
        crate::web::fleet,
        tuning::post_tune_colors,
        tuning::get_pixel,
        tuning::get_raw_frame,
        trial::post_trial,
        trial::get_trial,
        trial::delete_trial
    ),
    components(schemas(
        Status,
        api::GoalRequest,
        api::GoalPoint,
        api::GoalFollow,
        Ack,
        ErrorBody,
        Health,
        PrimitiveInfo,
        goals::GoalAck,
        goals::GoalView,
        goals::GoalsView,
        crate::control::MissionRequest,
        lab::PlannerView,
        lab::PlannerChoice,
        lab::ExperimentView,
        lab::ExperimentWait,
        lab::SimReset,
        lab::SimResetAck,
        crate::fleet::FleetView,
        crate::fleet::RigView,
        crate::fleet::FleetPose,
        crate::fleet::CommandReply,
        crate::sim::GoalPath,
        tuning::TuneRequest,
        tuning::PixelBox,
        tuning::TuneProposal,
        tuning::PixelView,
        trial::TrialRequest,
        crate::trial::TrialView,
        crate::trial::TrialState,
        crate::trial::TrialPrimitive,
        crate::trial::TrialIteration
    )),
    modifiers(&GuardResponses)
)]
struct ApiDoc;

/// What the guard, the token layers and the connection limit add to every
/// operation, so that no handler's annotation repeats them: the bearer
/// `securitySchemes`; 401 on every mutation (and optional security on reads,
/// which `read_requires_token` protects); 400 (no Host, a Content-Length that is
/// not a number), 421 (another Host) and 413 (a declared length above the cap)
/// everywhere; 403 (cross-site) on mutations; 503 wherever the connection limit
/// applies (reads other than `GET /status`: commands keep reserved slots); 505 to
/// anything but HTTP/1.1. The page, its assets, the
/// health probes and this document need no token. An operation's own entry for
/// a code wins.
struct GuardResponses;

/// Paths that never need the token.
const OPEN_PATHS: [&str; 6] = [
    "/healthz",
    "/readyz",
    "/openapi.json",
    "/",
    "/assets/{file}",
    "/fleet",
];

impl utoipa::Modify for GuardResponses {
    fn modify(&self, api: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{
            Http, HttpAuthScheme, SecurityRequirement, SecurityScheme,
        };
        use utoipa::openapi::{ContentBuilder, Ref, RefOr, ResponseBuilder};
        let components = api.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(Http::new(HttpAuthScheme::Bearer)),
        );
        let error = |what: &str| {
            RefOr::T(
                ResponseBuilder::new()
                    .description(what)
                    .content(
                        "application/json",
                        ContentBuilder::new()
                            .schema(Some(Ref::from_schema_name("ErrorBody")))
                            .build(),
                    )
                    .build(),
            )
        };
        let bearer = || SecurityRequirement::new("bearer", Vec::<String>::new());
        for (path, item) in api.paths.paths.iter_mut() {
            let ops = [
                ("get", item.get.as_mut()),
                ("put", item.put.as_mut()),
                ("post", item.post.as_mut()),
                ("delete", item.delete.as_mut()),
            ];
            let open = OPEN_PATHS.contains(&path.as_str());
            for (method, op) in ops {
                let Some(op) = op else { continue };
                let mutating = method != "get";
                let r = &mut op.responses.responses;
                if open {
                    op.security = Some(vec![SecurityRequirement::default()]);
                } else {
                    op.security = Some(if mutating {
                        vec![bearer()]
                    } else {
                        vec![SecurityRequirement::default(), bearer()]
                    });
                    r.entry("401".into()).or_insert_with(|| {
                        error("A token is configured and the request lacks it (reads: only with `read_requires_token`)")
                    });
                }
                r.entry("400".into()).or_insert_with(|| {
                    error("No Host header, one of Host, Authorization, Content-Length or Origin sent twice, or a Content-Length that is not a number")
                });
                r.entry("431".into()).or_insert_with(|| {
                    error("The request head (request line and headers) is above 64 KiB")
                });
                r.entry("505".into())
                    .or_insert_with(|| error("The request is not HTTP/1.1 (HTTP/1.0 is refused)"));
                r.entry("421".into()).or_insert_with(|| {
                    error("The Host header names another server (see `[http] allowed_hosts`)")
                });
                r.entry("413".into()).or_insert_with(|| {
                    error("Content-Length above `[http] body_limit_bytes` (answered at once; the connection closes)")
                });
                if mutating {
                    r.entry("403".into()).or_insert_with(|| {
                        error("A cross-site request (`Origin` or `Sec-Fetch-Site` names another site)")
                    });
                }
                // Every 4xx body is the one error shape, also where an annotation
                // could not name it (the page's routes live below `http`).
                for (code, resp) in r.iter_mut() {
                    if let (true, RefOr::T(resp)) = (code.starts_with('4'), resp) {
                        let plain = resp.content.is_empty()
                            || resp.content.values().all(|c| c.schema.is_none());
                        if plain {
                            resp.content.clear();
                            resp.content.insert(
                                "application/json".into(),
                                ContentBuilder::new()
                                    .schema(Some(Ref::from_schema_name("ErrorBody")))
                                    .build(),
                            );
                        }
                    }
                }
                let reserved = mutating || path == "/status";
                if !reserved {
                    r.entry("503".into()).or_insert_with(|| {
                        error("At the connection limit (commands and GET /status are still served)")
                    });
                }
            }
        }
    }
}

/// Sets the bounds the mission enforces in the document: a goal point and a
/// waypoint inside `reachable` (beyond it the answer is 422, which a client can
/// then tell from the document), a waypoint's tolerance from the planner's
/// `tolerance_m` to 0.5 m, its dwell 0 to 3600 s, 1 to 100 waypoints, and the
/// tag's alphabet; the lab's bodies likewise: a simulator reset inside `tank`,
/// experiment and trial names as tags, and the planners `PUT /planner` takes.
fn doc_limits(api: &mut utoipa::openapi::OpenApi, reachable: &Rect, tank: &Rect, tolerance_m: f64) {
    use utoipa::openapi::schema::{Object, Schema};
    use utoipa::openapi::RefOr;
    let Some(c) = api.components.as_mut() else {
        return;
    };
    let number = |o: &mut Object, lo: f64, hi: f64| {
        o.minimum = Some(lo.into());
        o.maximum = Some(hi.into());
    };
    let tag = |o: &mut Object| {
        o.min_length = Some(1);
        o.max_length = Some(64);
        o.pattern = Some("^[A-Za-z0-9_.-]{1,64}$".into());
    };
    for name in [
        "GoalPoint",
        "Waypoint",
        "GoalFollow",
        "MissionRequest",
        "SimReset",
        "ExperimentWait",
        "PlannerChoice",
    ] {
        // A reset may put the robot anywhere in the tank; goals only where the
        // planner reaches.
        let r = if name == "SimReset" { tank } else { reachable };
        let Some(RefOr::T(Schema::Object(obj))) = c.schemas.get_mut(name) else {
            continue;
        };
        for (key, prop) in obj.properties.iter_mut() {
            let RefOr::T(Schema::Object(o)) = prop else {
                continue;
            };
            match key.as_str() {
                "x_m" => number(o, r.min.x, r.max.x),
                "y_m" => number(o, r.min.y, r.max.y),
                "tolerance_m" => number(o, tolerance_m, 0.5),
                "dwell_s" => number(o, 0.0, 3600.0),
                "tag" | "experiment" | "trial" => tag(o),
                "kind" if name == "PlannerChoice" => {
                    o.enum_values = Some(
                        lab::PLANNER_CHOICES
                            .iter()
                            .map(|k| serde_json::Value::from(*k))
                            .collect(),
                    );
                }
                _ => {}
            }
        }
        if name == "MissionRequest" {
            if let Some(RefOr::T(Schema::Array(a))) = obj.properties.get_mut("waypoints") {
                a.min_items = Some(1);
                a.max_items = Some(100);
            }
        }
    }
    // The reset's ball path: every point of it inside the tank. (A circle's
    // centre inside the tank does not keep its rim there: that stays a 422.)
    if let Some(RefOr::T(Schema::OneOf(one))) = c.schemas.get_mut("GoalPath") {
        for variant in one.items.iter_mut() {
            let RefOr::T(Schema::Object(obj)) = variant else {
                continue;
            };
            // Closed, as the handler refuses unknown keys (utoipa leaves an
            // internally tagged enum's variants open).
            obj.additional_properties = Some(Box::new(
                utoipa::openapi::schema::AdditionalProperties::FreeForm(false),
            ));
            for (key, prop) in obj.properties.iter_mut() {
                match (key.as_str(), prop) {
                    ("x_m", RefOr::T(Schema::Object(o))) => number(o, tank.min.x, tank.max.x),
                    ("y_m", RefOr::T(Schema::Object(o))) => number(o, tank.min.y, tank.max.y),
                    ("from_m" | "to_m" | "center_m", p) => *p = RefOr::T(tank_point(tank)),
                    ("points_m", RefOr::T(Schema::Array(a))) => {
                        a.items = utoipa::openapi::schema::ArrayItems::RefOrSchema(Box::new(
                            RefOr::T(tank_point(tank)),
                        ));
                        a.min_items = Some(1);
                    }
                    _ => {}
                }
            }
        }
    }
}

/// A point `[x, y]` (metres) inside `tank`, as a JSON Schema tuple.
fn tank_point(tank: &Rect) -> utoipa::openapi::schema::Schema {
    use utoipa::openapi::schema::{ArrayBuilder, ArrayItems, ObjectBuilder, Schema, Type};
    let coord = |lo: f64, hi: f64| {
        Schema::Object(
            ObjectBuilder::new()
                .schema_type(Type::Number)
                .minimum(Some(lo))
                .maximum(Some(hi))
                .build(),
        )
    };
    let mut a = ArrayBuilder::new()
        .prefix_items([coord(tank.min.x, tank.max.x), coord(tank.min.y, tank.max.y)])
        .min_items(Some(2))
        .max_items(Some(2))
        .build();
    a.items = ArrayItems::False;
    Schema::Array(a)
}

/// The OpenAPI document, generated from the handlers' annotations and types.
pub fn openapi() -> utoipa::openapi::OpenApi {
    ApiDoc::openapi()
}

/// The OpenAPI document of a daemon whose planner reaches `reachable` in
/// `tank` with `tolerance_m` (the bounds of goals, waypoints and resets).
pub fn openapi_for(reachable: &Rect, tank: &Rect, tolerance_m: f64) -> utoipa::openapi::OpenApi {
    let mut api = openapi();
    doc_limits(&mut api, reachable, tank, tolerance_m);
    api
}

/// What the daemon's token settings require, for the document it serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DocAuth {
    /// No token configured: nothing needs one, and no 401 can come.
    Open,
    /// A token on mutations; reads are open.
    Mutations,
    /// A token on mutations and on reads (`read_requires_token`).
    Everything,
}

/// Makes the document's security say what this daemon requires: the generated one
/// describes every setting at once (reads optionally secured, 401 on every
/// protected route), which a client of a daemon without a token must not believe.
pub fn apply_auth(api: &mut utoipa::openapi::OpenApi, auth: DocAuth) {
    use utoipa::openapi::security::SecurityRequirement;
    for (path, item) in api.paths.paths.iter_mut() {
        if OPEN_PATHS.contains(&path.as_str()) {
            continue;
        }
        let ops = [
            (false, item.get.as_mut()),
            (true, item.put.as_mut()),
            (true, item.post.as_mut()),
            (true, item.delete.as_mut()),
        ];
        for (mutating, op) in ops {
            let Some(op) = op else { continue };
            let needs = match auth {
                DocAuth::Open => false,
                DocAuth::Mutations => mutating,
                DocAuth::Everything => true,
            };
            if needs {
                op.security = Some(vec![SecurityRequirement::new(
                    "bearer",
                    Vec::<String>::new(),
                )]);
            } else {
                op.security = Some(vec![SecurityRequirement::default()]);
                op.responses.responses.remove("401");
            }
        }
    }
}
