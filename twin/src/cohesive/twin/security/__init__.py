"""Fleet security on the operator's side: certificates, key folders, the ACL from the key table."""
