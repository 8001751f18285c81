"""Campaigns: both methods over many randomised problems (issue 10); see docs/campaigns.md.

Importable API: :class:`VariantRanges`, :func:`draw_variant`, :func:`build_variant`,
:func:`run_task`, :func:`run_campaign`, the engines, :func:`summarise`.
"""

from benchmarks.campaign.campaign import CampaignConfigError, run_campaign
from benchmarks.campaign.engines import DaskEngine, LocalEngine, make_engine
from benchmarks.campaign.ranges import RangesError, VariantRanges
from benchmarks.campaign.runs import CampaignConfig, run_status, run_task
from benchmarks.campaign.summary import summarise, wilson_interval
from benchmarks.campaign.variants import InvalidVariant, Variant, build_variant, draw_variant

__all__ = [
    "CampaignConfig",
    "CampaignConfigError",
    "DaskEngine",
    "InvalidVariant",
    "LocalEngine",
    "RangesError",
    "Variant",
    "VariantRanges",
    "build_variant",
    "draw_variant",
    "make_engine",
    "run_campaign",
    "run_status",
    "run_task",
    "summarise",
    "wilson_interval",
]
