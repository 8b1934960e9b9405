"""``python -m attitude_campaign``: the attitude-campaign command."""

from __future__ import annotations

from attitude_campaign.cli import main

raise SystemExit(main())
