"""Isotropic linear-elastic materials, conversions in the ``X_from_Y`` style, dental presets.

Units throughout the simulation: **mm, N, MPa** (so stresses in MPa = N/mm², energies in
N·mm = mJ). The package converts nothing: give E in MPa and lengths in mm.

Sources of the presets: ``/work/shared/materials.md`` §3.1 of the project, which cites

* [T1] Prog. Orthod. 2016, doi:10.1186/s40510-016-0130-4, table 1;
* [T2] Int. J. Environ. Res. Public Health 2023, 20(3):1889, doi:10.3390/ijerph20031889, table 1;
* [T3] PMC4946000, table 3;
* [R1] Richert et al. (2020) Materials 13(15):3280, doi:10.3390/ma13153280;
* [P1] J. Med. Biol. Eng. 2022, doi:10.1007/s40846-022-00724-5.
"""

from __future__ import annotations

from dataclasses import dataclass

from slicefem._errors import InputError

__all__ = [
    "PRESETS",
    "Material",
    "bulk_from_young_poisson",
    "lame_from_young_poisson",
    "preset",
    "shear_from_young_poisson",
    "young_poisson_from_bulk_shear",
    "young_poisson_from_lame",
]

UNITS = {"length": "mm", "force": "N", "stress": "MPa", "energy": "N mm"}


def lame_from_young_poisson(E: float, nu: float) -> tuple[float, float]:
    """Lamé parameters ``(lambda, mu)`` from Young's modulus and Poisson's ratio.

    Examples
    --------
    >>> lame_from_young_poisson(2.6, 0.3)
    (1.5, 1.0)
    """
    _check(E, nu)
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    mu = E / (2.0 * (1.0 + nu))
    return float(lam), float(mu)


def young_poisson_from_lame(lam: float, mu: float) -> tuple[float, float]:
    """``(E, nu)`` from the Lamé parameters.

    Examples
    --------
    >>> E, nu = young_poisson_from_lame(1.5, 1.0)
    >>> round(E, 12), round(nu, 12)
    (2.6, 0.3)
    """
    E = mu * (3.0 * lam + 2.0 * mu) / (lam + mu)
    nu = lam / (2.0 * (lam + mu))
    return float(E), float(nu)


def shear_from_young_poisson(E: float, nu: float) -> float:
    """Shear modulus ``G = E / (2 (1 + nu))``."""
    _check(E, nu)
    return float(E / (2.0 * (1.0 + nu)))


def bulk_from_young_poisson(E: float, nu: float) -> float:
    """Bulk modulus ``K = E / (3 (1 - 2 nu))``."""
    _check(E, nu)
    return float(E / (3.0 * (1.0 - 2.0 * nu)))


def young_poisson_from_bulk_shear(K: float, G: float) -> tuple[float, float]:
    """``(E, nu)`` from bulk and shear moduli.

    Examples
    --------
    >>> E, nu = young_poisson_from_bulk_shear(bulk_from_young_poisson(10.0, 0.25),
    ...                                       shear_from_young_poisson(10.0, 0.25))
    >>> round(E, 12), round(nu, 12)
    (10.0, 0.25)
    """
    E = 9.0 * K * G / (3.0 * K + G)
    nu = (3.0 * K - 2.0 * G) / (2.0 * (3.0 * K + G))
    return float(E), float(nu)


def _check(E: float, nu: float) -> None:
    if not E > 0:
        raise InputError(f"Young's modulus E must be > 0 (MPa); got {E}")
    if not -1.0 < nu < 0.5:
        raise InputError(f"Poisson's ratio nu must lie in (-1, 0.5); got {nu}")


@dataclass(frozen=True, slots=True)
class Material:
    """An isotropic linear-elastic material.

    Attributes
    ----------
    E : float
        Young's modulus in MPa.
    nu : float
        Poisson's ratio, in (-1, 0.5).
    name : str, default: ""
    source : str, default: ""
        Where the values come from.
    """

    E: float
    nu: float
    name: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "E", float(self.E))
        object.__setattr__(self, "nu", float(self.nu))
        _check(self.E, self.nu)

    @property
    def lame(self) -> tuple[float, float]:
        """``(lambda, mu)`` in MPa."""
        return lame_from_young_poisson(self.E, self.nu)

    @property
    def shear_modulus(self) -> float:
        """``G = mu`` in MPa."""
        return shear_from_young_poisson(self.E, self.nu)

    @property
    def bulk_modulus(self) -> float:
        """``K`` in MPa."""
        return bulk_from_young_poisson(self.E, self.nu)

    def __repr__(self) -> str:
        nm = f" {self.name!r}" if self.name else ""
        return f"<Material{nm}: E={self.E:g} MPa, nu={self.nu:g}>"


_T1 = "[T1] Prog. Orthod. 2016, doi:10.1186/s40510-016-0130-4, table 1"
_T2 = "[T2] Int. J. Environ. Res. Public Health 2023, 20:1889, doi:10.3390/ijerph20031889, table 1"
_T3 = "[T3] PMC4946000, table 3"
_R1 = "[R1] Richert et al., Materials 2020, 13:3280, doi:10.3390/ma13153280"
_P1 = "[P1] J. Med. Biol. Eng. 2022, doi:10.1007/s40846-022-00724-5 (range 0.01-68.9 MPa)"

#: Named presets (E in MPa). Typical values of ``materials.md`` §3.1 with their sources.
PRESETS: dict[str, Material] = {m.name: m for m in (
    Material(84100.0, 0.33, "enamel", f"E {_T1}; nu {_T2} (80 GPa/0.33)"),
    Material(18600.0, 0.31, "dentin", f"{_R1}; {_T2}; {_T3} (18.62 GPa/0.31)"),
    Material(2.0, 0.45, "pulp", f"{_T1} (2 MPa/0.45); {_T2}, {_T3} 2.1 MPa/0.45"),
    Material(18600.0, 0.31, "cementum", f"{_T2} (18.6 GPa/0.31); {_T3} 18 GPa"),
    Material(68.9, 0.45, "pdl", f"{_P1}; {_T2} 66.7 MPa/0.49; {_T3} 50 MPa/0.49 (Rees)"),
    Material(13700.0, 0.30, "cortical_bone", f"{_T3} (13.7 GPa/0.30); {_T1} 13.8; {_T2} 14.5"),
    Material(1370.0, 0.30, "cancellous_bone", f"{_T2} (1.37 GPa/0.30); range 0.345-2.5 GPa"),
    Material(140.0, 0.45, "gutta_percha",
             "Friedman et al. 1975, J Dent Res 54:921, as quoted in post/endo FE papers"),
    Material(14000.0, 0.27, "composite",
             "restorative FE papers, 12-16.6 GPa / 0.24-0.30 (brand-dependent; not verified)"),
    Material(7000.0, 0.30, "resin_cement", "restorative FE papers, 6-8 GPa / 0.30 (not verified)"),
    Material(205000.0, 0.30, "zirconia", "Y-TZP, 200-210 GPa / 0.30-0.31 as commonly quoted"),
    Material(117000.0, 0.33, "titanium", f"{_T3} (117 GPa/0.33)"),
    Material(40000.0, 0.26, "glass_fibre_post",
             "axial ~40 GPa; Plotino et al. 2007, Dent Mater 23:1129 (flexural 24-40 GPa)"),
)}
_ALIASES = {"periodontal_ligament": "pdl", "ligament": "pdl", "bone": "cortical_bone",
            "cortical": "cortical_bone", "cancellous": "cancellous_bone",
            "trabecular_bone": "cancellous_bone", "gutta-percha": "gutta_percha",
            "ti": "titanium", "y-tzp": "zirconia", "fibre_post": "glass_fibre_post"}


def preset(name: str) -> Material:
    """The named dental preset (case-insensitive; spaces and dashes read as ``_``).

    Raises
    ------
    InputError
        For an unknown name; the message lists the known ones.

    Examples
    --------
    >>> preset("Dentin")
    <Material 'dentin': E=18600 MPa, nu=0.31>
    """
    key = str(name).strip().lower().replace(" ", "_")
    key = _ALIASES.get(key, _ALIASES.get(key.replace("_", "-"), key)).replace("-", "_")
    if key not in PRESETS:
        raise InputError(f"unknown material preset {name!r}; known: {', '.join(sorted(PRESETS))}")
    return PRESETS[key]
