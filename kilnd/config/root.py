"""The daemon's whole configuration (cross-references are checked by kilnd.config.checks)."""

from __future__ import annotations

from pydantic import model_validator

from kilnd.algorithms.kiln_sections import SectionRC
from kilnd.algorithms.rc_model import Shell, SliceRC, convective_resistance, layer_rc
from kilnd.config.base import Strict
from kilnd.config.drive import Drive
from kilnd.config.loop import Loop
from kilnd.config.parts import DrivePart, SectionsPart, ThermalPart
from kilnd.config.points import drive_points, thermal_points
from kilnd.config.process import Burner, Pyrometer
from kilnd.config.safety import Alarms, InputChecks
from kilnd.config.scanner import AnyDevice, scanner_inputs
from kilnd.config.sections import Sections, section_points, section_problems
from kilnd.config.sim import Sim
from kilnd.config.thermal import Geometry, Material, Thermal
from kilnd.config.zenoh import ZenohSettings
from kilnd.signals.points import Point


class Backend(Strict):
    # A name in kilnd.runtime.backends' registry: "sim" = the in-process simulated kiln.
    kind: str = "sim"


class Recording(Strict):
    # Renames a recording's columns for replay and estimate, vendor name -> bus name, e.g. a
    # LabVIEW export: "Slice1_TC_N" = "thermal/slice/1/t2". `--column-map FILE` overrides it.
    columns: dict[str, str] = {}


class KilndConfig(Strict):
    site: str = ""
    backend: Backend = Backend()
    zenoh: ZenohSettings = ZenohSettings()
    loop: Loop = Loop()
    devices: dict[str, AnyDevice]  # a scanner is a device too (kilnd.config.scanner)
    materials: dict[str, Material] = {}
    geometries: dict[str, Geometry] = {}
    thermal: Thermal = Thermal()  # the lab kiln's slices ...
    sections: Sections | None = None  # ... or a production kiln's sections (a shell scanner)
    pyrometers: list[Pyrometer] = []
    burner: Burner
    drive: Drive
    signals: InputChecks = InputChecks()
    alarms: Alarms = Alarms()
    sim: Sim | None = None
    recording: Recording = Recording()

    @model_validator(mode="after")
    def _one_kiln(self) -> KilndConfig:
        if self.sections is None and not self.thermal.slices:
            raise ValueError("a config needs [[thermal.slices]] (the lab kiln) or [sections] (a production kiln)")
        if self.sections is not None and self.thermal.slices:
            raise ValueError("give [[thermal.slices]] (the lab kiln) or [sections] (a production kiln), not both")
        return self

    def problems(self) -> list[str]:
        """Cross-reference and consistency problems, one 'field.path: message' each."""
        from kilnd.config.checks import problems

        return problems(self) + section_problems(self)

    def inputs(self):
        """(field path, channel reference) of every device channel the config uses."""
        for i, sl in enumerate(self.thermal.slices):
            for node in ("t1", "t2", "t3", "t4"):
                ref = getattr(sl, node)
                if ref is not None:
                    yield f"thermal.slices[{i}].{node}", ref
        for k, p in enumerate(self.pyrometers):
            yield f"pyrometers[{k}].input", p.input
        if self.sections is not None:
            yield from self.sections.inputs()
        yield "burner.fuel", self.burner.fuel
        yield "burner.air", self.burner.air
        d = self.drive
        yield "drive.encoder", d.encoder
        yield "drive.armature_current", d.armature_current
        yield "drive.command", d.command
        yield from scanner_inputs(self.devices)

    def slice_rc(self) -> SliceRC:
        """R/C of every slice: given directly, or derived from geometry and materials (eqs 1-2)."""
        rows = []
        for sl in self.thermal.slices:
            if sl.rc is not None:
                rows.append(sl.rc.model_dump())
                continue
            assert sl.geometry is not None  # a slice has rc or a geometry (validated)
            geo = self.geometries[sl.geometry]
            row = {}
            for idx, layer in enumerate(geo.layers, start=1):
                shells = [Shell(p.r_in, p.r_out, **self.materials[p.material].model_dump()) for p in layer.parts]
                row[f"r{idx}"], row[f"c{idx}"] = layer_rc(shells, geo.length_m)
            row["r_air"] = convective_resistance(geo.layers[-1].parts[-1].r_out, geo.length_m, geo.h_air)
            rows.append(row)
        return SliceRC.from_values(rows)

    def section_rc(self) -> SectionRC:
        """R/C of every production-kiln section ([sections]: given, or from the geometry)."""
        assert self.sections is not None
        return self.sections.section_rc(self.materials)

    def thermal_points(self) -> list[Point]:
        """The thermal task's inputs (:func:`kilnd.config.points.thermal_points`, or for a
        production kiln :func:`kilnd.config.sections.section_points`)."""
        if self.sections is not None:
            return section_points(self.sections, self.burner, self.devices)
        return thermal_points(self.thermal, self.pyrometers, self.burner)

    def drive_points(self) -> tuple[list[Point], list[Point]]:
        """The drive task's inputs and outputs (:func:`kilnd.config.points.drive_points`)."""
        return drive_points(self.drive)

    def drive_part(self) -> DrivePart:
        inputs, outputs = self.drive_points()
        return DrivePart(
            self.drive,
            self.loop.drive,
            self.signals,
            self.alarms,
            inputs,
            outputs,
            publish_truth=self.zenoh.publish_sim_truth,
        )

    def sections_part(self) -> SectionsPart:
        assert self.sections is not None
        return SectionsPart(
            self.sections,
            self.loop.thermal,
            self.section_rc(),
            self.burner,
            self.signals,
            self.alarms,
            self.thermal_points(),
            revolution_s=self.sections.nominal_revolution_s(self.drive.speed_ref_rpm),
            publish_truth=self.zenoh.publish_sim_truth,
        )

    def thermal_part(self) -> ThermalPart:
        digital = frozenset(name for name, dev in self.devices.items() if dev.model == "mfc-serial")
        return ThermalPart(
            self.thermal,
            self.loop.thermal,
            self.slice_rc(),
            self.burner,
            self.signals,
            self.alarms,
            self.thermal_points(),
            digital_devices=digital,
            publish_truth=self.zenoh.publish_sim_truth,
        )
