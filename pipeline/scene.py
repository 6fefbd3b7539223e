"""The scene file: the one place a TOML shot description is parsed, validated and given defaults.

Every key is declared once below (`SECTIONS`) with its type, default, unit and allowed range; the
README's key table is generated from the same declarations (`python -m pipeline keys`). Unknown
keys, wrong types and out-of-range values raise `SceneError` naming the file, the key path and what
was expected; so do a camera that cannot render and a scene one of whose stages would need more
memory than the budget (`pipeline.budget`, TEARSHEET_MEMORY_BUDGET). The result is a tree of frozen
dataclasses shared by every stage.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pipeline.sheetgrid import sheet_problem

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class SceneError(ValueError):
    """A scene file that cannot be used; the message is one line for the user."""


# --- key declarations ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Key:
    """One scene key: its TOML name, type, default, unit, help text and range check."""

    name: str
    kind: str  # "float", "int", "str", "vec2", "vec3", "bool"
    default: Any
    unit: str
    doc: str
    check: Callable[[Any], bool] | None = None
    expected: str = ""  # what the check wants, for the error message
    choices: tuple[str, ...] = ()
    optional: bool = False  # default None means "derived" (documented in doc)
    absent: str = "derived"  # the key table's default column for an optional key left out
    shell_only: bool = False  # only `[simulation] mechanics = "shell"` reads it: an error with "paper"


def _positive(v: Any) -> bool:
    return v > 0


def one_partition_name(v: str) -> bool:
    """A SLURM partition name as sbatch takes one: no whitespace, comma (a list), semicolon or quote."""
    return not any(c.isspace() or c in ",;'\"" for c in v)


def _non_negative(v: Any) -> bool:
    return v >= 0


def _unit_interval(v: Any) -> bool:
    return 0.0 <= v <= 1.0


def _rgb_unit(v: Any) -> bool:
    return all(0.0 <= c <= 1.0 for c in v)


def _rgb_nonneg(v: Any) -> bool:
    return all(c >= 0.0 for c in v)


SHEET_KEYS = (
    Key("width", "float", 0.297, "m", "sheet size along x (A4 landscape)", _positive, "> 0"),
    Key("height", "float", 0.210, "m", "sheet size along y", _positive, "> 0"),
    Key("resolution", "int", 24, "cells", "mesh cells along the longer side (the memory budget may allow fewer: "
        "see \"Memory budget\")",
        lambda v: 2 <= v <= 1000, "2 ≤ resolution ≤ 1000"),
    Key("mesh", "str", "grid", "", "\"grid\": square cells with alternating diagonals; "
        "\"jittered\": Delaunay triangulation of jittered grid points (cracks do not follow grid lines)",
        choices=("grid", "jittered")),
    Key("jitter", "float", 0.3, "cell", "\"jittered\" only: largest point offset as a fraction of the cell size",
        lambda v: 0.0 <= v <= 0.45, "0 ≤ jitter ≤ 0.45"),
)

MATERIAL_KEYS = (
    Key("youngs_modulus", "float", 4.0e9, "Pa", "Young's modulus E (office paper 2–6 GPa)", _positive, "E > 0"),
    Key("poisson_ratio", "float", 0.3, "", "Poisson ratio ν",
        lambda v: 0.0 <= v < 0.5, "0 ≤ ν < 0.5"),
    Key("thickness", "float", 1.0e-4, "m", "sheet thickness (office paper ≈ 0.1 mm)", _positive, "> 0"),
    Key("toughness", "float", 1.0, "N", "τ: a node breaks when the largest eigenvalue of its separation "
        "tensor exceeds τ (paper §3.2.4)", _positive, "τ > 0"),
    Key("model", "str", "cst", "", "\"cst\": linear constant-strain triangles in plane stress; "
        "\"truss\": the paper's model, every triangle edge a bar with k = EA/l (with fibres each bar takes "
        "the directional modulus E(φ) of its direction); the shell's membrane is always \"cst\" (another value is "
        "an error there)", choices=("cst", "truss")),
    Key("fibre_angle", "float", 0.0, "deg", "fibre (machine) direction, counter-clockwise from the sheet's x axis",
        lambda v: -360.0 <= v <= 360.0, "-360 ≤ fibre_angle ≤ 360"),
    Key("stiffness_ratio", "float", 1.0, "", "r = E along / E across the fibres (1: isotropic; real paper "
        "1.75–4); E₁ = E√r, E₂ = E/√r, ν₁₂ = ν√r, ν₂₁ = ν/√r, G₁₂ = E/(2(1 + ν)) (Huber; docs/physics.md)",
        lambda v: 0.05 <= v <= 20.0, "0.05 ≤ stiffness_ratio ≤ 20"),
    Key("toughness_ratio", "float", 1.0, "", "ρ = τ across / τ along the fibres: a crack that cuts the fibres "
        "needs τ√ρ, one that runs along them τ/√ρ, in between τ(n) = τ_across (n·f)² + τ_along (n·f⊥)² for "
        "the opening normal n", lambda v: 0.05 <= v <= 20.0, "0.05 ≤ toughness_ratio ≤ 20"),
    Key("formation_amplitude", "float", 0.0, "", "a: standard deviation of the log of the formation factor "
        "exp(a g(x)) that scales stiffness and toughness per element (g: seeded Gaussian field, unit variance; "
        "0: uniform sheet)", lambda v: 0.0 <= v <= 2.0, "0 ≤ formation_amplitude ≤ 2"),
    Key("formation_length", "float", 5.0e-3, "m", "correlation length ℓ of the formation field (flocs are mm to cm)",
        _positive, "> 0"),
    Key("criterion", "str", "paper", "", "\"paper\": break where λ_max(ζ) > τ (paper §3.2.4; depends on element "
        "size); \"length_scaled\": break where λ_max(ζ) > τ h/h_ref with h the local element size, so τ/h_ref "
        "is a toughness per unit length and crack paths converge under refinement", choices=("paper", "length_scaled")),
    Key("reference_length", "float", 0.0125, "m", "\"length_scaled\" only: the element size h_ref at which τ "
        "is the paper's τ (the default mesh's cell size)", _positive, "> 0"),
    Key("density", "float", 800.0, "kg/m³", "shell only: mass density ρ (80 g/m² office paper at 0.1 mm); the mass "
        "per area ρ t carries inertia and gravity", _positive, "> 0", shell_only=True),
    Key("fracture_energy", "float", None, "J/m²", "shell only: Γ, the energy a tear dissipates per unit crack area "
        "(office paper of the order of 1e4; a trouser test tears at F = Γ t / 2). Trial breaks (the node the paper's "
        "criterion picks, and each crack tip in four directions; fibre law and formation scale Γ as they scale τ) "
        "are cut and relaxed, and the best is kept when it releases at least Γ t ℓ (ℓ the rest length of crack "
        "it adds); replaces `toughness`, `criterion` and `reference_length` (README \"Tearing energy\")",
        _positive, "Γ > 0", optional=True, absent="none (τ)",
        shell_only=True),
)

SIMULATION_KEYS = (
    Key("steps", "int", 40, "", "number of steps; step 0 is the unloaded sheet, so steps + 1 meshes are written",
        lambda v: 0 <= v <= 100000, "0 ≤ steps ≤ 100000"),
    Key("seed", "int", 0, "", "the one seed behind all randomness (jittered mesh, formation, crack noise, "
        "render sampler)", lambda v: 0 <= v < 2**32, "0 ≤ seed < 2^32"),
    Key("max_breaks_per_step", "int", 1, "", "at most this many nodes break per step, largest load ratio first, "
        "each farther than 3 local element sizes from the others, remeshed one after the other (paper: 1)",
        lambda v: 1 <= v <= 10000, "1 ≤ max_breaks_per_step ≤ 10000"),
    Key("solver", "str", "auto", "", "linear solver for F = K u: \"splu\" (SuperLU, direct), \"cholmod\" "
        "(CHOLMOD via scikit-sparse, direct), \"pcg\" (conjugate gradients warm-started from the previous step, "
        "preconditioned by the last factorization); \"auto\": cholmod when scikit-sparse is installed, else splu. "
        "The shell's Newton takes CHOLMOD (SuperLU without scikit-sparse) itself: only \"auto\" there",
        choices=("auto", "splu", "cholmod", "pcg")),
    Key("mechanics", "str", "paper", "", "\"paper\": the paper's 2D linear step applied for good (Sato et al.); "
        "\"shell\": a geometrically nonlinear thin shell in 3D (St. Venant–Kirchhoff membrane, Kirchhoff–Love "
        "bending, gravity, time), tearing by the same criterion on its membrane stress or its faces' "
        "(`fracture_stress`; README \"Shell mechanics\")",
        choices=("paper", "shell")),
    Key("integrator", "str", "implicit_euler", "", "shell only: \"implicit_euler\": each step is one frame of "
        "`time_step` seconds in `substeps` implicit Euler substeps (Newton on the incremental potential; first "
        "order in time); \"bdf2\": the same substeps by the second-order backward differentiation formula (the "
        "same kind of potential, from the last two substeps; the first substep is implicit Euler's): second order "
        "where the motion is smooth (a falling piece's error falls 4x per doubling of `substeps`, implicit "
        "Euler's 2x), less where the sheet wrinkles (README \"Known limits\"); "
        "\"static\": the equilibrium under each step's loads, continued from the previous step (no inertia; "
        "pieces without an anchor are held)", choices=("implicit_euler", "bdf2", "static"), shell_only=True),
    Key("time_step", "float", 1.0 / 24.0, "s", "shell only: simulated time per step (one frame; 1/24 s)",
        lambda v: 0.0 < v <= 10.0, "0 < time_step ≤ 10", shell_only=True),
    Key("substeps", "int", 8, "", "shell only: time-integration substeps per step (Δt = time_step / substeps; "
        "with \"static\": load increments)",
        lambda v: 1 <= v <= 10000, "1 ≤ substeps ≤ 10000", shell_only=True),
    Key("gravity", "vec3", (0.0, 0.0, -9.81), "m/s²", "shell only: gravitational acceleration (z towards the "
        "viewer, so the default pulls the sheet away from the default camera)", shell_only=True),
    Key("damping_mass", "float", 0.0, "1/s", "shell only: Rayleigh mass-proportional damping α, a force −α M v "
        "(air drag of the whole sheet; damps slow swinging)", _non_negative, "≥ 0", shell_only=True),
    Key("damping_stiffness", "float", 0.0, "s", "shell only: Rayleigh stiffness-proportional damping β, a force "
        "−β K v (internal friction; damps fast vibration)", _non_negative, "≥ 0", shell_only=True),
    Key("newton_tolerance", "float", 1.0e-6, "m", "shell only: Newton stops when its largest position update "
        "(and edge rotation times the element size) falls below this (1 µm: 1 % of the paper's thickness)", lambda v: 0.0 < v <= 1.0,
        "0 < newton_tolerance ≤ 1", shell_only=True),
    Key("newton_iterations", "int", 50, "", "shell only: most Newton iterations (each a factorization) per substep; the "
        "endgame's chord steps, which reuse the last factorization, come on top, as many again at most (the log and the "
        "step record say when a substep stops unconverged)", lambda v: 1 <= v <= 10000, "1 ≤ newton_iterations ≤ 10000",
        shell_only=True),
    Key("ground", "float", None, "m", "shell only: height of a ground plane z = ground that the sheet cannot pass "
        "through (a barrier within one sheet thickness of it; README \"Shell mechanics\")",
        lambda v: v < 0.0, "ground < 0 (below the sheet at z = 0)", optional=True, absent="none",
        shell_only=True),
    Key("contact", "bool", False, "", "shell only: the sheet's torn pieces and folds do not pass through each other "
        "(IPC barrier and continuous collision detection, ipctk; primitives within 1.5 element sizes of each other "
        "in rest space are not tested; README \"Shell mechanics\")", shell_only=True),
    Key("fracture_stress", "str", "membrane", "", "shell only: the stress the fracture criterion reads: "
        "\"membrane\" (second Piola–Kirchhoff, rest frame) or \"faces\": the worse of the sheet's two faces, "
        "σ_m ∓ 6 M / t² (membrane ± bending; README \"Shell mechanics\")", choices=("membrane", "faces"),
        shell_only=True),
)

TEXTURE_KEYS = (
    Key("fringe_width", "float", 2.0e-3, "m", "width of the torn-edge strip on each side of a crack "
        "(paper fibres are 1–5 mm long)", _positive, "> 0"),
    Key("texel_size", "float", 25.0e-6, "m", "physical size of one alpha-map texel (≈ a fibre's width; at most "
        "fringe_width / 2, two texels across the fringe)", _positive, "> 0"),
    Key("octaves", "int", 5, "", "turbulence octaves n (paper eq. 9); octaves finer than 2 texels are dropped",
        lambda v: 1 <= v <= 16, "1 ≤ octaves ≤ 16"),
    Key("noise_scale", "float", 4.0e-3, "m", "period of the coarsest noise octave along the crack",
        _positive, "> 0"),
    Key("fibre_amount", "float", 0.5, "", "strength of the fine fibre strands leaving the torn outline (0: none)",
        _unit_interval, "0 ≤ fibre_amount ≤ 1"),
    Key("seed_offset", "int", 0, "", "added to [simulation].seed for the crack noise",
        lambda v: 0 <= v < 2**31, "0 ≤ seed_offset < 2^31"),
)

RENDER_KEYS = (
    Key("width", "int", 640, "px", "image width (width × height within the memory budget: see \"Memory "
        "budget\")", lambda v: 1 <= v <= 16384, "1 ≤ width ≤ 16384"),
    Key("height", "int", 480, "px", "image height", lambda v: 1 <= v <= 16384, "1 ≤ height ≤ 16384"),
    Key("spp", "int", 64, "", "samples per pixel", lambda v: 1 <= v <= 65536, "1 ≤ spp ≤ 65536"),
    Key("variant", "str", "auto", "", "Mitsuba variant; \"auto\" tries cuda_ad_rgb, then llvm_ad_rgb, then "
        "scalar_rgb (the TEARSHEET_VARIANT environment variable overrides)",
        choices=("auto", "cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")),
    Key("fov", "float", 35.0, "deg", "horizontal field of view of the perspective camera",
        lambda v: 1.0 <= v <= 170.0, "1 ≤ fov ≤ 170"),
    Key("camera_position", "vec3", None, "m", "camera position in sheet coordinates (z towards the viewer); "
        "default: in front of the sheet's centre, far enough to frame it (shell: to frame the whole shot's 3D "
        "bounding box, stepped back by its depth too)", optional=True),
    Key("camera_target", "vec3", None, "m", "point the camera looks at; default: the sheet's centre (shell: the "
        "centre of the whole shot's 3D bounding box)",
        optional=True),
    Key("key_light", "float", 8.0, "W/(m²·sr)", "radiance of the area light in front of the sheet",
        _non_negative, "≥ 0"),
    Key("back_light", "float", 4.0, "W/(m²·sr)", "radiance of the area light behind the sheet (shows translucency)",
        _non_negative, "≥ 0"),
    Key("reflectance", "vec3", (0.76, 0.75, 0.72), "", "diffuse reflectance R of the paper, linear RGB",
        _rgb_unit, "each channel in [0, 1]"),
    Key("transmittance", "vec3", (0.21, 0.19, 0.16), "", "diffuse transmittance T of the paper, linear RGB "
        "(R + T ≤ 1 per channel)", _rgb_unit, "each channel in [0, 1]"),
    Key("background", "vec3", (0.18, 0.18, 0.18), "W/(m²·sr)", "radiance of the environment seen behind the sheet, "
        "linear RGB",
        _rgb_nonneg, "each channel ≥ 0"),
    Key("sampler", "str", "ldsampler", "", "\"ldsampler\": low-discrepancy (0,2)-sequence, spp rounded up to a "
        "power of 4, at least 4 (the log says so); \"multijitter\": correlated multi-jittered, spp rounded up "
        "to a grid of ⌊√spp⌋ columns (the log says so); \"independent\": uniform random",
        choices=("ldsampler", "multijitter", "independent")),
    Key("seed_per_frame", "bool", False, "", "derive each frame's sampler seed from [simulation].seed and the step "
        "(grain moves with the paper instead of staying fixed on the screen); false: every frame uses the seed"),
    Key("denoise", "bool", False, "", "denoise the beauty with Open Image Denoise (pyoidn), guided by the albedo "
        "and normal layers; the noisy beauty stays in the file as noisy.R/G/B"),
    Key("split_width", "float", 0.6e-3, "m", "depth into the paper over which a torn edge thins through its "
        "thickness (split depth 1 on the outline, 0 at this distance): lighter, more translucent paper",
        _positive, "> 0"),
)

FARM_KEYS = (
    Key("partition", "str", "", "", "SLURM partition of the farm's jobs (\"\": the cluster's default)",
        one_partition_name, "one partition name (no spaces, commas, semicolons or quotes)"),
    Key("time_limit", "int", 0, "min", "wall-clock limit per task (0: the partition's or queue's limit)",
        _non_negative, "≥ 0"),
    Key("cpus_per_task", "int", 1, "cores", "CPU cores per task; also the render's thread count",
        lambda v: 1 <= v <= 4096, "1 ≤ cpus_per_task ≤ 4096"),
    Key("mem", "int", 0, "MiB", "memory per task (0: the cluster's default)", _non_negative, "≥ 0"),
    Key("retries", "int", 1, "", "extra attempts of a failing task before it is reported",
        lambda v: 0 <= v <= 10, "0 ≤ retries ≤ 10"),
)

SECTIONS: dict[str, tuple[Key, ...]] = {
    "sheet": SHEET_KEYS,
    "material": MATERIAL_KEYS,
    "simulation": SIMULATION_KEYS,
    "texture": TEXTURE_KEYS,
    "render": RENDER_KEYS,
    "farm": FARM_KEYS,
}


# --- the parsed scene ---------------------------------------------------------------------------

def _section_class(name: str, keys: tuple[Key, ...], extra: tuple = ()) -> type:
    fields = [(k.name, Any, field(default=k.default)) for k in keys] + list(extra)
    return dataclasses.make_dataclass(name, fields, frozen=True)


@dataclass(frozen=True)
class Cut:
    """A pre-cut slit: the rest mesh is cut along the polyline `points` (m, sheet coordinates, at
    least 2) before step 0; the slit is a crack born at step 0."""

    points: tuple[tuple[float, float], ...]
    key: str


# [sheet] also holds `cuts`, an array of tables ([[sheet.cuts]]), parsed apart from the plain keys.
Sheet = _section_class("Sheet", SHEET_KEYS, (("cuts", Any, field(default=())),))
Material = _section_class("Material", MATERIAL_KEYS)
Simulation = _section_class("Simulation", SIMULATION_KEYS)
Texture = _section_class("Texture", TEXTURE_KEYS)
Render = _section_class("Render", RENDER_KEYS)
Farm = _section_class("Farm", FARM_KEYS)
_SECTION_CLASSES = {"sheet": Sheet, "material": Material, "simulation": Simulation,
                    "texture": Texture, "render": Render, "farm": Farm}


Box = tuple[tuple[float, float], tuple[float, float]]  # ((xmin, ymin), (xmax, ymax)), m, rest space


@dataclass(frozen=True)
class FixedPoint:
    """A fixed (Dirichlet) point; `at` in sheet coordinates (m), snapped to the nearest node, or a
    rest-space rectangle `box` (every node inside or on its border; then `at` is None)."""

    at: tuple[float, float] | None
    key: str  # key path for messages, e.g. "[[loads.fixed]][1]"
    radius: float = 0.0  # m: every node within it is held (0: the nearest node only)
    box: Box | None = None


@dataclass(frozen=True)
class ForcePoint:
    """A force (N, (fx, fy, fz); fz = 0 unless the scene is a shell) applied every step at the node
    nearest `at` (m), or spread over a `radius` or a `box`, times its load curve: `keys`
    ((t, scale), ...) with t the step number, linear between keys, clamped (None: scale 1)."""

    at: tuple[float, float] | None
    force: tuple[float, float, float]
    key: str
    keys: tuple[tuple[float, float], ...] | None = None
    radius: float = 0.0  # m: spread over the nodes within it by nodal area (0: the nearest node)
    box: Box | None = None


@dataclass(frozen=True)
class GripPoint:
    """A grip: the node nearest `at` (m) (or every node within `radius`, or in `box`) is moved by
    `displacement` (m per step, (dx, dy, dz)) times its load curve `keys` (as for forces), a
    prescribed (Dirichlet) displacement instead of a force. Instead of a displacement per step a grip
    may follow `path` ((t, dx, dy, dz), ...): its offset from the rest position at step t, linear in
    between and clamped outside (then `displacement` is None); each path point is (t, dx, dy, dz, rx,
    ry, rz), the last three a rotation vector (degrees) about the grip's centre (`grip_centre`) applied
    before the offset (0 when the scene gives 4 numbers). With `stiffness` k (shell only) its nodes
    are not prescribed but pulled towards their targets by springs of total stiffness k (N/m), split by
    nodal area: a compliant hand or load train."""

    at: tuple[float, float] | None
    displacement: tuple[float, float, float] | None
    key: str
    keys: tuple[tuple[float, float], ...] | None = None
    radius: float = 0.0  # m: every node within it is gripped (0: the nearest node only)
    box: Box | None = None
    path: tuple[tuple[float, ...], ...] | None = None
    stiffness: float | None = None  # N/m: a spring (a hand, a testing machine's load train) instead of rigid


@dataclass(frozen=True)
class Loads:
    fixed: tuple[FixedPoint, ...]
    force: tuple[ForcePoint, ...]
    grip: tuple[GripPoint, ...] = ()


# The sections each stage reads, and so its digest covers (a stage reads everything upstream of it).
STAGE_SECTIONS: dict[str, tuple[str, ...]] = {
    "simulate": ("sheet", "material", "loads", "simulation"),
    "texture": ("sheet", "material", "loads", "simulation", "texture"),
    "render": ("sheet", "material", "loads", "simulation", "texture", "render"),
}


@dataclass(frozen=True)
class Scene:
    """A validated scene. `digests[stage]` is the SHA-256 of the sections that stage reads
    (STAGE_SECTIONS, as canonical JSON: comments, layout, [farm] and later stages' sections do not
    change it); each stage records its own in its outputs and refuses inputs made from other
    sections. `digest` is the render stage's (every section but [farm]). `source` is the parsed
    document as canonical JSON, from which `replace` derives new scenes."""

    path: str
    name: str
    digest: str
    sheet: Any
    material: Any
    loads: Loads
    simulation: Any
    texture: Any
    render: Any
    farm: Any = Farm()
    digests: tuple[tuple[str, str], ...] = ()
    source: str = field(default="{}", repr=False)

    def error(self, key: str, message: str) -> SceneError:
        """A SceneError about `key` of this scene file."""
        return SceneError(f"{self.path}: {key}: {message}")

    def stage_digest(self, stage: str) -> str:
        """The digest of the sections `stage` ("simulate", "texture", "render") reads."""
        return dict(self.digests)[stage]

    def document(self) -> dict:
        """The scene as a TOML-shaped mapping (a fresh copy: editing it changes nothing here)."""
        return json.loads(self.source)

    def replace(self, changes: dict, name: str | None = None) -> "Scene":
        """A new scene with `changes` merged into this one's document and validated as a file is
        (same checks, same messages). Tables merge key by key, anything else (values, arrays such as
        `loads.fixed`) is replaced whole, and None removes a key (back to its default). E.g.
        `scene.replace({"sheet": {"resolution": 48}}, name="default_r48")`; `name` (default: this
        scene's) names the new scene's default build folder."""
        if not isinstance(changes, dict):
            raise SceneError(f"{self.path}: replace() takes a mapping of sections, got {type(changes).__name__}")
        return parse_scene(_merged(self.document(), _toml_shaped(changes)), name or self.name, self.path)

    def to_toml(self) -> str:
        """This scene as scene-file text (its sections, then the `[[loads.*]]` entries): what a farm
        job needs for a scene derived in Python. Loading the text gives the same scene and digests."""
        lines: list[str] = []
        doc = self.document()
        order = ["sheet", "material", "loads", "simulation", "texture", "render", "farm"]
        for section, table in sorted(doc.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else 99):
            if section == "loads":
                for kind, entries in table.items():
                    for entry in entries:
                        lines += ["", f"[[loads.{kind}]]"] + [f"{k} = {toml_value(v)}" for k, v in entry.items()]
            else:
                plain = {k: v for k, v in table.items() if not (section == "sheet" and k == "cuts")}
                lines += ["", f"[{section}]"] + [f"{k} = {toml_value(v)}" for k, v in plain.items()]
                for entry in table.get("cuts", []) if section == "sheet" else []:
                    lines += ["", "[[sheet.cuts]]"] + [f"{k} = {toml_value(v)}" for k, v in entry.items()]
        return "\n".join(lines).lstrip() + "\n"

    def write(self, path: str | Path) -> Path:
        """Write `to_toml()` to `path` (atomically) and return it."""
        from pipeline.io.atomic import write_bytes

        write_bytes(Path(path), self.to_toml().encode("utf-8"))
        return Path(path)


def _toml_shaped(value: Any) -> Any:
    """`value` with tuples as lists, as a TOML file parses (Python callers may pass tuples)."""
    if isinstance(value, dict):
        return {k: _toml_shaped(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_toml_shaped(v) for v in value]
    return value


def toml_value(value: Any) -> str:
    """A TOML literal for a parsed scene value (bool, int, float, string or list or tuple of them)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise SceneError(f"no TOML form for {value!r}")


def _merged(base: dict, changes: dict) -> dict:
    out = dict(base)
    for k, v in changes.items():
        if v is None:
            out.pop(k, None)
        elif isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merged(out[k], v)
        else:
            out[k] = v
    return out


# --- parsing ------------------------------------------------------------------------------------

def _fmt(v: Any) -> str:
    """A value quoted in an error message: as the scene file writes it (`toml_value`), or Python's
    repr where TOML has no form for it (a table inside a list, a value of a Python caller)."""
    try:
        return toml_value(v)
    except SceneError:
        return repr(v)


def _is_number(x: Any) -> bool:
    """A finite int or float (a bool is not a number here)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _coerce(path: str, keypath: str, key: Key, value: Any) -> Any:
    def bad(expected: str) -> SceneError:
        return SceneError(f"{path}: {keypath} = {_fmt(value)}, expected {expected}")

    if key.kind == "float":
        if not _is_number(value):
            raise bad("a number" + (f" ({key.unit})" if key.unit else ""))
        value = float(value)
    elif key.kind == "int":
        if not isinstance(value, int) or isinstance(value, bool):
            raise bad("an integer")
    elif key.kind == "bool":
        if not isinstance(value, bool):
            raise bad("true or false")
    elif key.kind == "str":
        if not isinstance(value, str):
            raise bad("a string" + (f": one of {', '.join(key.choices)}" if key.choices else ""))
        if key.choices and value not in key.choices:
            raise bad("one of " + ", ".join(f'"{c}"' for c in key.choices))
    elif key.kind in ("vec2", "vec3"):
        n = 2 if key.kind == "vec2" else 3
        if (not isinstance(value, list) or len(value) != n
                or not all(_is_number(x) for x in value)):
            raise bad(f"a list of {n} numbers" + (f" ({key.unit})" if key.unit else ""))
        value = tuple(float(x) for x in value)
    if key.check is not None and not key.check(value):
        raise bad(key.expected)
    return value


def _parse_section(path: str, name: str, table: Any) -> Any:
    keys = SECTIONS[name]
    if not isinstance(table, dict):
        raise SceneError(f"{path}: [{name}] must be a table")
    known = {k.name: k for k in keys}
    for k in table:
        if k not in known:
            raise SceneError(f"{path}: [{name}].{k}: unknown key (known: {', '.join(known)})")
    values = {k.name: _coerce(path, f"[{name}].{k.name}", k, table[k.name])
              for k in keys if k.name in table}
    return _SECTION_CLASSES[name](**values)


def _parse_point(path: str, keypath: str, value: Any, sheet: Any) -> tuple[float, float]:
    p = _coerce(path, keypath, Key("at", "vec2", None, "m", ""), value)
    if not (0.0 <= p[0] <= sheet.width and 0.0 <= p[1] <= sheet.height):
        raise SceneError(f"{path}: {keypath} = {_fmt(list(p))}, expected a point on the sheet "
                         f"[0, {sheet.width:g}] × [0, {sheet.height:g}] m")
    return p


def _parse_keys(path: str, keypath: str, value: Any) -> tuple[tuple[float, float], ...]:
    """A load curve: a non-empty list of [t, scale] pairs with strictly increasing t."""
    ok = (isinstance(value, list) and len(value) > 0
          and all(isinstance(p, list) and len(p) == 2 and all(_is_number(x) for x in p) for p in value))
    if ok:
        keys = tuple((float(p[0]), float(p[1])) for p in value)
        if all(b[0] > a[0] for a, b in zip(keys, keys[1:])):
            return keys
    raise SceneError(f"{path}: {keypath} = {_fmt(value) if not isinstance(value, dict) else 'a table'}, "
                     "expected a list of [t, scale] pairs (t = step number, increasing)")


_LOAD_ENTRIES = {  # kind: (required keys, optional keys); "at" may be replaced by "box"
    "fixed": (("at",), ("radius", "box")),
    "force": (("at", "force"), ("keys", "radius", "box")),
    "grip": (("at", "displacement"), ("keys", "radius", "box", "path", "stiffness")),
}
_MISSING = {"at": "[x, y] in m (or a box = [[xmin, ymin], [xmax, ymax]])", "force": "[fx, fy] or [fx, fy, fz] in N",
            "displacement": "[dx, dy] or [dx, dy, dz] in m per step (or a path = [[t, dx, dy, dz], ...])"}
_PLANAR = "out of the sheet's plane needs [simulation] mechanics = \"shell\" (the paper's mechanics is 2D)"


def _parse_vector(path: str, keypath: str, value: Any, unit: str) -> tuple[float, float, float]:
    """A vec2 or vec3 (a vec2 has z = 0), as a 3-tuple of floats."""
    if not (isinstance(value, list) and len(value) in (2, 3) and all(_is_number(x) for x in value)):
        raise SceneError(f"{path}: {keypath} = {_fmt(value) if not isinstance(value, dict) else 'a table'}, "
                         f"expected a list of 2 or 3 numbers ({unit})")
    v = tuple(float(x) for x in value)
    return v if len(v) == 3 else (v[0], v[1], 0.0)


def _parse_box(path: str, keypath: str, value: Any) -> Box:
    ok = (isinstance(value, list) and len(value) == 2
          and all(isinstance(c, list) and len(c) == 2 and all(_is_number(x) for x in c) for c in value))
    if ok:
        (x0, y0), (x1, y1) = value
        if x0 <= x1 and y0 <= y1:
            return (float(x0), float(y0)), (float(x1), float(y1))
    raise SceneError(f"{path}: {keypath} = {_fmt(value) if not isinstance(value, dict) else 'a table'}, "
                     "expected [[xmin, ymin], [xmax, ymax]] in m with xmin ≤ xmax and ymin ≤ ymax")


def _parse_path(path: str, keypath: str, value: Any) -> tuple[tuple[float, ...], ...]:
    """A grip path: a non-empty list of [t, dx, dy, dz] (or [t, dx, dy], or [t, dx, dy, dz, rx, ry, rz]
    with a rotation vector in degrees) with strictly increasing t; each point padded to 7 numbers."""
    ok = (isinstance(value, list) and len(value) > 0
          and all(isinstance(p, list) and len(p) in (3, 4, 7) and all(_is_number(x) for x in p) for p in value))
    if ok:
        pts = tuple(tuple(float(x) for x in p) + (0.0,) * (7 - len(p)) for p in value)
        if all(b[0] > a[0] for a, b in zip(pts, pts[1:])):
            return pts
    raise SceneError(f"{path}: {keypath} = {_fmt(value) if not isinstance(value, dict) else 'a table'}, "
                     "expected a list of [t, dx, dy], [t, dx, dy, dz] or [t, dx, dy, dz, rx, ry, rz] (t = step "
                     "number, increasing; offsets from rest in m; rotation vector in degrees)")


def _parse_loads(path: str, table: Any, sheet: Any, shell: bool) -> Loads:
    if not isinstance(table, dict):
        kinds = ", ".join(f"[[loads.{kind}]]" for kind in _LOAD_ENTRIES)
        raise SceneError(f"{path}: [loads] must be a table of {kinds} entries")
    for k in table:
        if k not in _LOAD_ENTRIES:
            raise SceneError(f"{path}: [loads].{k}: unknown key (known: {', '.join(_LOAD_ENTRIES)})")
    parsed: dict[str, list] = {kind: [] for kind in _LOAD_ENTRIES}
    radius_key = Key("radius", "float", 0.0, "m", "", _non_negative, "≥ 0")
    stiffness_key = Key("stiffness", "float", None, "N/m", "", _positive, "> 0")
    for kind, (required, optional) in _LOAD_ENTRIES.items():
        entries = table.get(kind, [])
        if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
            raise SceneError(f"{path}: [loads].{kind} must be an array of tables ([[loads.{kind}]])")
        allowed = required + optional
        for i, e in enumerate(entries, start=1):
            where = f"[[loads.{kind}]][{i}]"
            for k in e:
                if k not in allowed:
                    raise SceneError(f"{path}: {where}.{k}: unknown key (known: {', '.join(allowed)})")
            alternatives = {"at": "box", "displacement": "path"}
            for k in required:
                alt = alternatives.get(k)
                if alt in e and k in e:
                    raise SceneError(f"{path}: {where}.{alt}: given together with {k}, expected one of them")
                if k not in e and (alt is None or alt not in e):
                    raise SceneError(f"{path}: {where}.{k}: missing, expected {_MISSING[k]}")
            box = _parse_box(path, f"{where}.box", e["box"]) if "box" in e else None
            at = _parse_point(path, f"{where}.at", e["at"], sheet) if "at" in e else None
            if box is not None and "radius" in e:
                raise SceneError(f"{path}: {where}.radius: not with a box (the box names the nodes itself)")
            keys = _parse_keys(path, f"{where}.keys", e["keys"]) if "keys" in e else None
            radius = _coerce(path, f"{where}.radius", radius_key, e["radius"]) if "radius" in e else 0.0
            if kind == "fixed":
                parsed[kind].append(FixedPoint(at, where, radius, box))
            elif kind == "force":
                f = _parse_vector(path, f"{where}.force", e["force"], "N")
                if f[2] != 0.0 and not shell:
                    raise SceneError(f"{path}: {where}.force = {_fmt(e['force'])}: a force {_PLANAR}")
                parsed[kind].append(ForcePoint(at, f, where, keys, radius, box))
            else:
                d, route = None, None
                if "path" in e:
                    if keys is not None:
                        raise SceneError(f"{path}: {where}.keys: not with a path (the path gives the offset per step)")
                    route = _parse_path(path, f"{where}.path", e["path"])
                    if not shell and any(p[3] != 0.0 for p in route):
                        raise SceneError(f"{path}: {where}.path: a grip path {_PLANAR}")
                    if not shell and any(any(p[4:]) for p in route):
                        raise SceneError(f"{path}: {where}.path: a grip rotation needs [simulation] mechanics = "
                                         "\"shell\" (the paper's grips translate)")
                else:
                    d = _parse_vector(path, f"{where}.displacement", e["displacement"], "m per step")
                    if d[2] != 0.0 and not shell:
                        raise SceneError(f"{path}: {where}.displacement = {_fmt(e['displacement'])}: a grip "
                                         f"moving {_PLANAR}")
                stiffness = None
                if "stiffness" in e:
                    if not shell:
                        raise SceneError(f"{path}: {where}.stiffness: a spring grip needs [simulation] mechanics = "
                                         "\"shell\" (the paper's grips are prescribed displacements)")
                    stiffness = _coerce(path, f"{where}.stiffness", stiffness_key, e["stiffness"])
                parsed[kind].append(GripPoint(at, d, where, keys, radius, box, route, stiffness))
    fixed, grips = parsed["fixed"], parsed["grip"]
    if not shell and len(fixed) + len(grips) < 2:
        what = f"{len(fixed)} fixed point(s)" + (f" and {len(grips)} grip(s)" if grips else "")
        raise SceneError(f"{path}: [[loads.fixed]]: {what}, expected at least 2 "
                         "to remove the sheet's rigid motion")
    return Loads(tuple(fixed), tuple(parsed["force"]), tuple(grips))


def _parse_cuts(path: str, value: Any, sheet: Any) -> tuple[Cut, ...]:
    """[[sheet.cuts]]: each a table with `points`, a polyline of at least 2 points on the sheet."""
    if not isinstance(value, list) or not all(isinstance(e, dict) for e in value):
        raise SceneError(f"{path}: [sheet].cuts must be an array of tables ([[sheet.cuts]] with points = [[x, y], ...])")
    cuts = []
    for i, e in enumerate(value, start=1):
        where = f"[[sheet.cuts]][{i}]"
        for k in e:
            if k != "points":
                raise SceneError(f"{path}: {where}.{k}: unknown key (known: points)")
        if "points" not in e:
            raise SceneError(f"{path}: {where}.points: missing, expected [[x, y], ...] in m (at least 2 points)")
        pts = e["points"]
        if not isinstance(pts, list) or len(pts) < 2:
            raise SceneError(f"{path}: {where}.points = {_fmt(pts) if not isinstance(pts, dict) else 'a table'}, "
                             "expected a list of at least 2 [x, y] points in m")
        points = tuple(_parse_point(path, f"{where}.points[{j}]", q, sheet) for j, q in enumerate(pts, start=1))
        if any(a == b for a, b in zip(points, points[1:])):
            raise SceneError(f"{path}: {where}.points: two consecutive points are equal, expected a polyline")
        cuts.append(Cut(points, where))
    return tuple(cuts)


# Paper keys the shell does not read, and the one value it accepts for each (what it does itself).
SHELL_FIXED = {
    ("material", "model"): ("cst", "the shell's membrane is the constant-strain triangle"),
    ("simulation", "solver"): ("auto", "the shell's Newton takes CHOLMOD (SuperLU without scikit-sparse)"),
}


def _check_mechanics(path: str, doc: dict, shell: bool) -> None:
    """Refuse shell-only keys in a paper scene, and in a shell scene a paper key set to a value the
    shell would ignore (SHELL_FIXED): nothing is silently ignored."""
    if shell:
        for (section, name), (value, why) in SHELL_FIXED.items():
            table = doc.get(section)
            if isinstance(table, dict) and name in table and table[name] != value:
                raise SceneError(f"{path}: [{section}].{name} = {_fmt(table[name])}: {why}; with [simulation] "
                                 f"mechanics = \"shell\" only {_fmt(value)} (or remove the key)")
        return
    for section, keys in SECTIONS.items():
        table = doc.get(section)
        if not isinstance(table, dict):
            continue
        for k in keys:
            if k.shell_only and k.name in table:
                raise SceneError(f"{path}: [{section}].{k.name}: only the shell mechanics reads it; set "
                                 "[simulation] mechanics = \"shell\" or remove the key")


def _check_shell_stiffness(path: str, mat: Any) -> None:
    """Refuse a shell material whose stiffnesses or mass are beyond float64 (E t, E t³/12, ρ t): the
    potential would be infinite from the first Newton iterate."""
    E, t, rho = mat.youngs_modulus, mat.thickness, mat.density
    for what, value in (("membrane stiffness E t", E * t), ("bending stiffness E t³/12", E * t * t * t / 12.0),
                        ("mass per area ρ t", rho * t)):
        if not math.isfinite(value):
            raise SceneError(f"{path}: [material].youngs_modulus = {_fmt(E)}, [material].thickness = {_fmt(t)}, "
                             f"[material].density = {_fmt(rho)}: the {what} is beyond float64; expected a "
                             "sheet's values (paper: E about 4e9 Pa, thickness about 1e-4 m, density about 800 "
                             "kg/m³)")


def parse_scene_text(text: str, path: str = "<scene>") -> Scene:
    """Parse and validate scene TOML `text`; `path` is used in messages and for the scene name."""
    if text.startswith("\ufeff"):
        raise SceneError(f"{path}: starts with a UTF-8 byte-order mark; save the file as UTF-8 without BOM")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: not valid TOML: {exc}") from None
    return parse_scene(doc, Path(path).stem, path)


def parse_scene(mapping: dict, name: str, path: str | None = None) -> Scene:
    """Validate a TOML-shaped `mapping` of sections (what a scene file parses to) into a Scene named
    `name`, with exactly a file's checks and messages; messages start with `path` (default: `name`)."""
    path = name if path is None else str(path)
    doc = _toml_shaped(mapping) if isinstance(mapping, dict) else mapping
    if not isinstance(doc, dict):
        raise SceneError(f"{path}: a scene is a mapping of sections, got {type(doc).__name__}")
    allowed = set(SECTIONS) | {"loads"}
    for k in doc:
        if k not in allowed:
            raise SceneError(f"{path}: [{k}]: unknown section (known: {', '.join(sorted(allowed))})")
    sheet_table = doc.get("sheet", {})
    cuts_value = sheet_table.get("cuts") if isinstance(sheet_table, dict) else None
    if isinstance(sheet_table, dict) and "cuts" in sheet_table:
        sheet_table = {k: v for k, v in sheet_table.items() if k != "cuts"}
    parts = {name_: _parse_section(path, name_, sheet_table if name_ == "sheet" else doc.get(name_, {}))
             for name_ in SECTIONS}
    if cuts_value is not None:
        parts["sheet"] = dataclasses.replace(parts["sheet"], cuts=_parse_cuts(path, cuts_value, parts["sheet"]))
    sh = parts["sheet"]
    problem = sheet_problem(sh.width, sh.height, sh.resolution)
    if problem is not None:
        raise SceneError(f"{path}: [sheet].width = {_fmt(sh.width)}, [sheet].height = {_fmt(sh.height)}: {problem}")
    shell = parts["simulation"].mechanics == "shell"
    _check_mechanics(path, doc, shell)
    if shell:
        _check_shell_stiffness(path, parts["material"])
    tx = parts["texture"]
    if tx.texel_size > tx.fringe_width / 2:
        raise SceneError(f"{path}: [texture].texel_size = {_fmt(tx.texel_size)}, [texture].fringe_width = "
                         f"{_fmt(tx.fringe_width)}, expected texel_size ≤ fringe_width / 2 (an alpha map at least "
                         "2 texels across the torn fringe)")
    if "loads" not in doc and not shell:
        raise SceneError(f"{path}: [loads]: missing, expected [[loads.fixed]] (at least 2) and [[loads.force]] entries")
    loads = _parse_loads(path, doc.get("loads", {}), parts["sheet"], shell)
    r = parts["render"]
    for c in range(3):
        if r.reflectance[c] + r.transmittance[c] > 1.0:
            raise SceneError(f"{path}: [render].reflectance = {_fmt(list(r.reflectance))}, "
                             f"[render].transmittance = {_fmt(list(r.transmittance))}, expected reflectance + "
                             f"transmittance ≤ 1 per channel (channel {c} sums to "
                             f"{r.reflectance[c] + r.transmittance[c]:g})")
    _check_camera(path, parts["sheet"], r)
    digests = tuple((stage, content_digest(doc, sections)) for stage, sections in STAGE_SECTIONS.items())
    scene = Scene(path=path, name=name, digest=dict(digests)["render"], loads=loads, digests=digests,
                  source=json.dumps(doc, sort_keys=True, default=str), **parts)
    _check_memory(scene)
    return scene


# A camera point farther than this many sheet diagonals from the sheet's centre is refused: the
# renderer works in float32, so beyond it the sheet no longer has a position of its own (and far
# enough the clip planes overflow).
CAMERA_MAX_DIAGONALS = 1.0e4
# The camera must stand at least this far (m) from its target: Mitsuba's near clip plane is 1e-3 of
# that distance and must be positive.
CAMERA_MIN_DISTANCE = 1.0e-6


def _check_camera(path: str, sheet: Any, r: Any) -> None:
    """Refuse a camera that cannot render: position at its target, or absurdly far from the sheet."""
    centre = (sheet.width / 2, sheet.height / 2, 0.0)
    far = CAMERA_MAX_DIAGONALS * math.hypot(sheet.width, sheet.height)
    for key in ("camera_position", "camera_target"):
        p = getattr(r, key)
        if p is not None and math.dist(p, centre) > far:
            raise SceneError(f"{path}: [render].{key} = {_fmt(list(p))}, expected a point within "
                             f"{far:.4g} m ({CAMERA_MAX_DIAGONALS:g} sheet diagonals) of the sheet's centre")
    if r.camera_position is not None:
        target = r.camera_target if r.camera_target is not None else centre
        if math.dist(r.camera_position, target) < CAMERA_MIN_DISTANCE:
            what = "[render].camera_target" if r.camera_target is not None else "the sheet's centre (the default target)"
            raise SceneError(f"{path}: [render].camera_position = {_fmt(list(r.camera_position))}, expected a "
                             f"point at least {CAMERA_MIN_DISTANCE:g} m from {what}")


def _check_memory(scene: "Scene") -> None:
    """Refuse a scene one of whose stages would need more memory than the budget (pipeline.budget)."""
    from pipeline import budget

    try:
        message = budget.over_budget(scene)
    except ValueError as exc:
        raise SceneError(f"{scene.path}: {exc}") from None
    if message is not None:
        raise SceneError(f"{scene.path}: {message}")


def content_digest(doc: dict, sections: tuple[str, ...]) -> str:
    """SHA-256 of the parsed scene `doc`'s `sections` (those present), as canonical JSON."""
    content = {k: v for k, v in doc.items() if k in sections}
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()


def load_scene(path: str | Path) -> Scene:
    """Read and validate the scene file at `path` (raises SceneError)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError(f"{path}: no such scene file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"{path}: cannot read: {exc}") from None
    return parse_scene_text(text, str(path))


def key_table_markdown() -> str:
    """The README's table of every scene key, generated from the declarations above."""
    rows = ["| key | type | default | unit | meaning |", "|---|---|---|---|---|"]
    for section, keys in SECTIONS.items():
        for k in keys:
            default = k.absent if k.default is None else _fmt(k.default)
            allowed = f" Allowed: {k.expected}." if k.expected else ""
            rows.append(f"| `[{section}] {k.name}` | {k.kind} | `{default}` | {k.unit} | {k.doc}.{allowed} |")
    rows.append("| `[[sheet.cuts]] points` | list of [x, y] | (no cuts) | m | a pre-cut slit: the rest mesh is cut "
                "along this polyline (at least 2 points on the sheet) before step 0, a crack born at step 0; it "
                "starts at the node nearest the first point (from an interior point the first cut opens one element "
                "to either side). |")
    rows.append("| `[[loads.fixed]] at` | vec2 | (paper: at least 2 fixed points or grips) | m | a fixed point, snapped "
                "to the nearest node (the snap distance is printed). Must be on the sheet. |")
    rows.append("| `[[loads.fixed]] radius`, `[[loads.force]] radius`, `[[loads.grip]] radius` | float | `0.0` | m | "
                "the load acts on every node within `radius` of `at` (a force split by nodal area), not just the "
                "nearest; a point load is singular, so mesh-independent results need a radius. Not with `box`. "
                "Allowed: ≥ 0. |")
    rows.append("| `[[loads.fixed]] box`, `[[loads.force]] box`, `[[loads.grip]] box` | [[xmin, ymin], [xmax, ymax]] "
                "| (none) | m | instead of `at`: every node in this rest-space rectangle or on its border (a clamp, a "
                "hand); a force is split by nodal area. A box holding no node is an error. |")
    rows.append("| `[[loads.force]] at`, `force` | vec2, vec2 or vec3 | (none) | m, N | a force applied every "
                "step at the node nearest `at`; not on a fixed node or grip. A z component needs the shell. |")
    rows.append("| `[[loads.force]] keys` | list of [t, scale] | (scale 1) | step, 1 | load curve: the force "
                "times scale(t) at step t, linear between keys (t increasing), clamped outside them. |")
    rows.append("| `[[loads.grip]] at`, `displacement` | vec2, vec2 or vec3 | (none) | m, m per step | a moving grip: "
                "the node nearest `at` is displaced by `displacement` every step (prescribed, not a force). A z "
                "component needs the shell. |")
    rows.append("| `[[loads.grip]] keys` | list of [t, scale] | (scale 1) | step, 1 | load curve of the grip's "
                "displacement, as for forces; not with `path`. |")
    rows.append("| `[[loads.grip]] path` | list of [t, dx, dy], [t, dx, dy, dz] or [t, dx, dy, dz, rx, ry, rz] "
                "| (none) | step, m, deg | instead of `displacement`: the grip's offset from its rest position at "
                "step t, linear in between, clamped outside (t increasing; a missing dz is 0); in the shell the "
                "offset is reached linearly over each step's substeps. Shell only: rx, ry, rz turn the grip by "
                "that rotation vector (degrees, world axes, interpolated component-wise) about its centre (its "
                "box's centre or `at`) before the offset; a turning grip holds its nodes, not the director at its "
                "border. |")
    rows.append("| `[[loads.grip]] stiffness` | float | (rigid) | N/m | shell only: the grip's nodes are not "
                "prescribed but pulled towards their targets by springs of this total stiffness, split by nodal "
                "area (a compliant hand, a testing machine's load train; README \"Tearing energy\"); its reaction "
                "is the springs' pull and the step record's energy gains \"springs\". A spring grip holds no "
                "director. Allowed: > 0. |")
    return "\n".join(rows)
