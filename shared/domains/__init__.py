"""The four PAnDR domains as registered Gymnasium environments."""

from shared.domains.catalogue import DOMAINS, DomainSpec, Variant, catalogue_json, get_domain

__all__ = ["DOMAINS", "DomainSpec", "Variant", "catalogue_json", "get_domain"]
